"""What the benchmarks that write a JSON report share: paths and stores as the report records them, and the
write."""

from __future__ import annotations

import os
from pathlib import Path

from gaudp.io import atomic_write_json, relative_to_root

ROOT = Path(__file__).resolve().parents[1]


def repo_path(path: str | os.PathLike) -> str:
    """A path as a report records it: relative to the repository where it lies inside it."""
    return relative_to_root(path, ROOT)


def store_report(path: str | os.PathLike) -> dict:
    """An episode store as a report records it: what it holds (task, episode count, seeds), which says what was
    measured on any machine, beside its path, which says where it was on this one."""
    from gaudp.data import EpisodeStore

    store = EpisodeStore.open(path)
    seeds = sorted(int(e["seed"]) for e in store.episodes)
    return {"path": repo_path(path), "task": store.spec.task, "episodes": len(seeds), "seeds": seeds}


def write_report(path: str | os.PathLike | None, report: dict) -> None:
    """The report as JSON at `path` (its folder made), written atomically; nothing without a path."""
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, report)
