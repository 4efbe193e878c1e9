"""How far a running job is, read from the files it writes (a training's metrics.jsonl, an evaluation's
episodes.jsonl), and the wall time it has left at the pace of its last steps or episodes."""

from __future__ import annotations

import json
import os
import statistics
from dataclasses import dataclass
from pathlib import Path

from gaudp.experiments.jobs import Job
from gaudp.training import POLICY_STEPS, StepCheckpoints


@dataclass
class JobProgress:
    done: int  # training steps or evaluation episodes finished
    total: int
    left_s: float  # wall seconds still to run, at the median time of the last steps or episodes
    successes: int | None = None  # an evaluation's so far

    def note(self, unit: str) -> str:
        wins = f", {self.successes} successes" if self.successes is not None else ""
        return f"{unit} {self.done:,}/{self.total:,}{wins}"


def _run_steps(out: Path) -> int:
    """A training run's length in steps from its config.json, or for a run sized in epochs from its
    summary.json (0 before it has one); OSError, ValueError or KeyError where they are unreadable."""
    steps = int(json.loads((out / "config.json").read_text())["train"]["steps"])
    if steps <= 0 and (out / "summary.json").exists():
        steps = int(json.loads((out / "summary.json").read_text()).get("max_steps") or 0)
    return steps


def train_progress(
    out: str | os.PathLike, recent: int = 50, since: float | None = None
) -> JobProgress | None:
    """How far a training run in `out` is, from its config.json (the run's length) and the last lines of its
    metrics.jsonl (one per logged step, with its step time); None before it has logged a step. With `since` (a
    time.time()), a metrics file last written before then is an earlier attempt's, which a run restarted from
    its start is about to overwrite, so it says nothing yet."""
    out = Path(out)
    config, metrics = out / "config.json", out / "metrics.jsonl"
    if not (config.exists() and metrics.exists()):
        return None
    if since is not None and metrics.stat().st_mtime < since:
        return None
    try:
        steps = _run_steps(out)
        with open(metrics, "rb") as fh:
            start = max(0, fh.seek(0, os.SEEK_END) - 200 * recent)
            fh.seek(start)
            tail = fh.read().decode(errors="replace").splitlines()[1 if start else 0 :]
    except (OSError, ValueError, KeyError):
        return None
    lines = []
    for t in tail[-recent:]:
        try:
            lines.append(json.loads(t))
        except ValueError:
            continue  # a line cut by a kill or still being written
    lines = [x for x in lines if isinstance(x, dict) and "step" in x]
    times = [float(x["step_time_s"]) for x in lines if "step_time_s" in x]
    if not times or steps <= 0:
        return None
    step = int(lines[-1]["step"])
    return JobProgress(step, steps, max(0, steps - step) * statistics.median_high(times))


def eval_progress(job: Job) -> JobProgress | None:
    """How far an evaluation is, from the episodes its episodes.jsonl holds (one line per finished seed) over
    the episodes it runs, its workers sharing what is left; None before its first episode."""
    from gaudp.evaluate.episode_log import read_episodes

    rows, _ = read_episodes(Path(job.out) / "episodes.jsonl")
    times = [float(r["wall_s"]) for r in rows if "wall_s" in r]
    total = int(job.protocol.get("episodes") or 0)
    if not times or not total:
        return None
    left = max(0, total - len(rows)) * statistics.median_high(times) / job.workers
    return JobProgress(len(rows), total, left, successes=sum(bool(r.get("success")) for r in rows))


def kept_fraction(job: Job) -> float:
    """The share of a job that a rerun keeps from an earlier attempt, in [0, 1]: a training's latest step
    checkpoint over its steps (it resumes there), an evaluation's finished episodes over its total (it resumes
    those seeds); 0 for other stages and where nothing is kept or the files are unreadable. A queued job's
    estimate is the rest of it."""
    try:
        if job.stage == "train":
            marker = StepCheckpoints(job.out, POLICY_STEPS).marker
            if not marker.is_file():
                return 0.0
            steps, done = _run_steps(Path(job.out)), int(json.loads(marker.read_text())["step"])
        elif job.stage == "eval":
            from gaudp.evaluate.episode_log import read_episodes

            rows, _ = read_episodes(Path(job.out) / "episodes.jsonl")
            steps, done = int(job.protocol.get("episodes") or 0), len(rows)
        else:
            return 0.0
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0
    return min(max(done / steps, 0.0), 1.0) if steps > 0 else 0.0


def job_progress(job: Job, since: float | None = None) -> JobProgress | None:
    """A running training's or evaluation's progress from its own files (None for other stages); `since` is
    when the job started (see train_progress; an evaluation's earlier episodes stay: it resumes them)."""
    if job.stage == "train":
        return train_progress(job.out, since=since)
    if job.stage == "eval":
        return eval_progress(job)
    return None
