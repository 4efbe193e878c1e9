"""The episodes.jsonl log of an evaluation: one line per finished episode, appended under a file lock and
fsynced, the truth a resumed evaluation, the runner's progress and the compute ledger read.

A line is one seed's outcome (success, steps, first success step), what the policy cost (calls, seconds) and
the episode's wall and CPU seconds. A kill can tear the last line; readers skip it, and a seed appears once
(the first line wins).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gaudp.types import EpisodeRecord

EPISODES_FILE = "episodes.jsonl"


def has_episode_log(folder: str | os.PathLike | None) -> bool:
    """Whether an evaluation's folder logged its episodes (per-seed outcomes: what pairing and replays need)."""
    return folder is not None and (Path(folder) / EPISODES_FILE).exists()


def read_episodes(path: Path) -> tuple[list[dict], bool]:
    """Unique (by seed, first wins) valid episode lines, and whether the file needs rewriting (a torn or
    repeated line)."""
    if not path.exists():
        return [], False
    rows, seen, dirty = [], set(), False
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            seed = int(row["seed"])
        except (ValueError, KeyError, TypeError):
            dirty = True  # a line torn by a kill
            continue
        if seed in seen:
            dirty = True
            continue
        seen.add(seed)
        rows.append(row)
    return rows, dirty


def cell_episodes(folder: str | os.PathLike, result: dict) -> list[dict]:
    """The episodes a cell's results.json counts, by seed: the lines of its episodes.jsonl whose seed lies in
    the result's seed_start..seed_end (a folder evaluated again with fewer episodes keeps the older lines,
    which its summary leaves out, and so must every reader that pairs or lists its seeds)."""
    rows, _ = read_episodes(Path(folder) / EPISODES_FILE)
    lo, hi = result.get("seed_start"), result.get("seed_end")
    if lo is not None and hi is not None:
        rows = [r for r in rows if int(lo) <= int(r["seed"]) <= int(hi)]
    return sorted(rows, key=lambda r: int(r["seed"]))


def append_episode(path: Path, row: dict) -> None:
    """Append one episode's line, durably, unless its seed is there already (two workers, or a resumed run,
    never count an episode twice)."""
    from filelock import FileLock

    line = json.dumps(row, sort_keys=True) + "\n"
    with FileLock(str(path) + ".lock"):
        done, _ = read_episodes(path)
        if any(int(r["seed"]) == int(row["seed"]) for r in done):
            return
        with open(path, "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())


def episode_row(record: EpisodeRecord, wall_s: float, files: list[str], cpu_s: float | None = None) -> dict:
    """One episodes.jsonl line. cpu_s: CPU seconds the episode's process used (simulation, rendering, policy),
    the compute ledger's measure; wall_s also counts any wait for a busy core."""
    m = record.meta
    fail = record.steps[-1].info.get("failure") if record.steps and not record.success else None
    return {
        "seed": record.seed,
        "success": bool(record.success),
        "steps": int(m["steps"]),
        "first_success_step": m.get("first_success_step"),
        "policy_calls": int(m.get("policy_calls", 0)),
        "policy_time_s": float(sum(m.get("policy_latency_s") or [])),
        "wall_s": float(wall_s),
        **({"cpu_s": round(float(cpu_s), 3)} if cpu_s is not None else {}),
        "timings": {k: round(float(v), 4) for k, v in m.get("timings", {}).items()},
        "failure": fail,
        "records": files,
        "source": record.source,
    }
