"""A run's metrics.jsonl: one JSON object per optimiser step, appended as the run goes, cut back on resume.

A kill can land mid-append and leave a torn last line, and a run may have logged steps past the checkpoint
it resumes from. Resuming rewrites the file (atomically) with only the complete lines up to that step, so
the resumed run's lines follow on as an uninterrupted run's would.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from gaudp.io import atomic_write_text


class MetricsLog:
    """Append-only JSONL of step records (each with a "step" key, 1-based: steps done after it)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    def resume_at(self, step: int) -> None:
        """Keep the complete lines of steps <= `step` (0: none); a torn or unparsable line is dropped."""
        if not self.path.is_file():
            return
        keep = [ln for ln in self.path.read_text().splitlines() if _logged_step(ln) <= step]
        atomic_write_text(self.path, "".join(ln + "\n" for ln in keep))

    def records(self) -> list[dict[str, Any]]:
        """The complete records in order (a torn or unparsable line, from a kill mid-append, is skipped)."""
        if not self.path.is_file():
            return []
        out = []
        for ln in self.path.read_text().splitlines():
            try:
                rec = json.loads(ln) if ln.strip() else None
            except ValueError:
                continue
            if isinstance(rec, dict):
                out.append(rec)
        return out

    def append(self, record: dict[str, Any]) -> None:
        """One line, flushed to the OS on return, so a reader (or a kill) sees whole records."""
        with open(self.path, "a") as f:
            f.write(json.dumps(record) + "\n")


def _logged_step(line: str) -> float:
    """The step a metrics line records; inf (never kept) for a blank, torn or non-object line.
    A complete record without a step counts as step 0, so it survives every resume."""
    try:
        rec = json.loads(line) if line.strip() else None
    except ValueError:
        return float("inf")
    if not isinstance(rec, dict):
        return float("inf")
    step = rec.get("step", 0)
    return step if isinstance(step, (int, float)) else float("inf")
