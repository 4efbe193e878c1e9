"""Step checkpoints of a training run: where each goes, the atomic "latest" marker, finding it, pruning.

What is inside a checkpoint directory is the loop's business (policy and reconstructor checkpoints have
their own formats, each written under a temporary name and renamed into place). This module owns the
run-level layout around them; a checkpoint is only ever named by the marker after it is complete, and the
marker is swapped atomically, so a kill at any moment leaves the previous latest checkpoint findable.

Two layouts exist on disk and both stay as they are, so every run already written resumes:
  policy:         RUN/checkpoints/step_00001000/ + RUN/checkpoints/latest.json  {"dir": NAME, "step": N}
  reconstructor:  RUN/step_0001000.ckpt/         + RUN/latest                   NAME + newline
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gaudp.errors import CorruptArtifactError
from gaudp.io import atomic_write_json, atomic_write_text


@dataclass(frozen=True)
class StepLayout:
    """subdir: folder under the run dir holding the checkpoints ("" = the run dir itself); a checkpoint is
    named step_<step, zero-padded to `digits`><suffix>; marker: the latest marker's file name, JSON
    {"dir", "step"} when it ends in .json, else the checkpoint's name as one line of text."""

    subdir: str
    digits: int
    suffix: str
    marker: str

    def name(self, step: int) -> str:
        return f"step_{step:0{self.digits}d}{self.suffix}"


POLICY_STEPS = StepLayout(subdir="checkpoints", digits=8, suffix="", marker="latest.json")
RECON_STEPS = StepLayout(subdir="", digits=7, suffix=".ckpt", marker="latest")


def write_marker(marker: Path, name: str, step: int) -> None:
    """Point `marker` at checkpoint `name` (a sibling of it); atomic, so readers see the old or the new one."""
    if marker.suffix == ".json":
        atomic_write_json(marker, {"dir": name, "step": step})
    else:
        atomic_write_text(marker, name + "\n")


def read_marker(marker: Path) -> str | None:
    """The checkpoint name `marker` holds; None when there is no marker (no checkpoint finished yet)."""
    if not marker.is_file():
        return None
    text = marker.read_text()
    if marker.suffix == ".json":
        try:
            name = json.loads(text)["dir"]
        except (ValueError, KeyError, TypeError) as e:
            raise CorruptArtifactError(f"{marker}: unreadable ({e})") from e
    else:
        name = text.strip()
    if not isinstance(name, str) or not name or Path(name).name != name:
        raise CorruptArtifactError(f"{marker}: names no checkpoint in its folder ({name!r})")
    return name


class StepCheckpoints:
    """The step checkpoints of one run under one layout."""

    def __init__(self, run_dir: str | os.PathLike, layout: StepLayout) -> None:
        self.layout = layout
        self.root = Path(run_dir) / layout.subdir if layout.subdir else Path(run_dir)
        self.marker = self.root / layout.marker

    def path(self, step: int) -> Path:
        return self.root / self.layout.name(step)

    def latest(self) -> Path | None:
        """The checkpoint the marker names (not checked for completeness: the loaders do that)."""
        name = read_marker(self.marker)
        return None if name is None else self.root / name

    def save(self, step: int, write: Callable[[Path], Any], keep: int) -> Path:
        """`write(path)` the checkpoint of `step` (atomically), mark it latest, prune to `keep`; its path."""
        path = self.path(step)
        write(path)
        write_marker(self.marker, path.name, step)
        self.prune(keep)
        return path

    def prune(self, keep: int) -> None:
        """Delete the oldest step checkpoints until `keep` remain (at least the latest, never deleted)."""
        latest = read_marker(self.marker)
        pattern = f"step_*{self.layout.suffix}"
        others = sorted(p for p in self.root.glob(pattern) if p.is_dir() and p.name != latest)
        for p in others[: max(0, len(others) - max(0, keep - 1))]:
            shutil.rmtree(p, ignore_errors=True)
