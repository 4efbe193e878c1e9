"""The compute ledger: what each finished job cost, and the tables a reader wants from it.

A job's wall and CPU seconds count only its last attempt: a training killed at a machine's end and resumed
on the next one restarts those clocks. Its own records do not: a training's metrics.jsonl holds one line per
optimisation step with that step's wall and CPU time, fetching its batch included (cut back to the
checkpoint on resume, so a redone step counts once), an evaluation's episodes.jsonl one line per episode
with its wall and CPU time. `work_of` sums those, so the ledger's `work_s` is the job's wall time over every
attempt and its `core_s` the CPU seconds its steps or episodes used (`core_measure` "cpu"): the core-hours,
which a wait for a busy core does not inflate. Records from before steps and episodes kept their CPU time
count wall time instead: a training's steps each times the threads it ran with (`reproduce --cores-per-job`;
a line from before steps recorded their threads takes the job's), an evaluation's episodes once (seconds one
core was held); on a machine shared with more processes than cores those overstate the compute (a single
attempt's `cpu_s` beside its `wall_s` shows by how much). The CPU seconds are the job's own process's, every
thread of it: DataLoader worker processes, other DDP ranks and GPU time are not in them.
"""

from __future__ import annotations

import json
import os
import statistics
from collections import defaultdict
from pathlib import Path

from gaudp.errors import BadInputError


def read_ledger_lines(path: Path) -> list[dict]:
    """The complete lines of a JSONL file (a torn last line, from a kill mid-write, is skipped)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def work_of(stage: str, out: str | os.PathLike) -> dict:
    """A finished job's work over all its attempts, read from its own records in `out`: train and recon
    (steps, work_s = summed step times, core_s = summed step CPU seconds with core_measure "cpu" where every
    step recorded them, else each step's time x its threads where every step recorded those), eval
    (episodes, work_s, the seconds spent in successful and in failed episodes, and core_s = summed episode CPU
    seconds with core_measure "cpu" where every episode recorded them). {} where the stage keeps no per-step
    records (collect, export)."""
    from gaudp.training.metrics import MetricsLog

    out = Path(out)
    if stage in ("train", "recon"):
        rows = [r for r in MetricsLog(out / "metrics.jsonl").records() if "step_time_s" in r]
        if rows:
            work = {"steps": len(rows), "work_s": round(sum(r["step_time_s"] for r in rows), 1)}
            work |= _cpu_work(rows, "step_cpu_s")
            if "core_s" not in work and all("threads" in r for r in rows):  # wall time at each step's threads
                work["core_s"] = round(sum(r["step_time_s"] * r["threads"] for r in rows), 1)
            return work
    if stage == "eval":
        eps = _episodes(out)
        if eps:
            ok = [e["wall_s"] for e in eps if e.get("success")]
            bad = [e["wall_s"] for e in eps if not e.get("success")]
            work = {
                "episodes": len(eps),
                "work_s": round(sum(ok) + sum(bad), 1),
                "success_s": round(sum(ok), 1),
                "failure_s": round(sum(bad), 1),
            }
            return work | _cpu_work(eps, "cpu_s")
    return {}


def _cpu_work(records: list[dict], key: str) -> dict:
    """core_s = the CPU seconds every record holds under `key`, measured as "cpu"; {} where one lacks it."""
    if not all(key in r for r in records):
        return {}
    return {"core_s": round(sum(float(r[key]) for r in records), 1), "core_measure": "cpu"}


def backfill_ledger(ledger: str | os.PathLike, outs: dict[str, str]) -> int:
    """Add the work fields to ledger lines that lack them (lines written before the job's records were
    summed), from the job outputs still on disk (`outs`: job id -> its output folder). Rewrites the file
    atomically only when a line changed; returns how many did."""
    from gaudp.io import atomic_write_text

    path = Path(ledger)
    lines, changed = read_ledger_lines(path), 0
    for r in lines:
        if "work_s" in r or r.get("id") not in outs:
            continue
        work = work_of(r["stage"], outs[r["id"]])
        if work:
            r.update(work)
            changed += 1
    if changed:
        atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in lines))
    return changed


def _episodes(folder: Path) -> list[dict]:
    """An eval folder's episodes, read as evaluation reads them (one per seed, torn lines skipped)."""
    from gaudp.evaluate.episode_log import read_episodes

    return read_episodes(Path(folder) / "episodes.jsonl")[0]


def read_ledgers(root: str | os.PathLike) -> list[dict]:
    """Every job's ledger line under `root`, each with its plan (the ledger's folder name) added.

    One line per (plan, job): where a job has several (two runners' branches merged, one side backfilled),
    the one with its work over every attempt wins, then the latest finished."""
    root = Path(root)
    if not root.is_dir():
        raise BadInputError(f"DIR: {root} is not a directory of results")
    best: dict[tuple[str, str], dict] = {}
    for p in sorted(root.rglob("ledger.jsonl")):
        for r in read_ledger_lines(p):
            line = {**r, "plan": p.parent.name}
            key = (line["plan"], str(line.get("id")))
            rank = ("work_s" in line, str(line.get("finished") or ""))
            old = best.get(key)
            if old is None or rank >= ("work_s" in old, str(old.get("finished") or "")):
                best[key] = line
    return list(best.values())


def threads_of(line: dict) -> int:
    """The cores a training or finetune line held: its recorded `threads`, else (a line written before they
    were recorded) its last attempt's CPU over wall seconds: 1.45-1.92 on two threads, at most 0.98 on one, in
    every such line in results/ (a longer wait for a core only lowers it). A training whose steps recorded
    their threads only in part (resumed across the change) counts all its steps at these."""
    if line.get("threads"):
        return int(line["threads"])
    wall, cpu = float(line.get("wall_s") or 0.0), float(line.get("cpu_s") or 0.0)
    return max(1, int(cpu / wall + 0.6)) if wall >= 60 else 1  # 1.4 and up: two threads


def core_seconds(line: dict) -> float:
    """A ledger line's compute: its work over every attempt where the job records one (the CPU seconds its steps
    or episodes used where they recorded them; else a training's steps' wall time, each times the threads it
    ran with, else times the line's threads; else an evaluation's episodes' wall time), else the CPU time of its
    last attempt (collect, export), never less than that CPU time (which also holds what runs between steps:
    a GauDP training's grid cache, checkpoints)."""
    if line.get("core_measure") == "cpu":
        return max(float(line["core_s"]), float(line.get("cpu_s") or 0.0))
    work = float(line.get("work_s") or 0.0)
    if line.get("core_s") is not None:
        work = float(line["core_s"])
    elif line.get("stage") in ("train", "recon"):
        work *= threads_of(line)
    return max(work, float(line.get("cpu_s") or 0.0))


def _h(seconds: float) -> str:
    return f"{seconds / 3600:.2f}"


def ledger_markdown(lines: list[dict], cores: int = 2) -> str:
    """Hours of one core per stage and per cell, and the plan's wall time on `cores` cores, as markdown."""
    if not lines:
        return "No ledger lines yet.\n"
    by_stage: dict[str, list[float]] = defaultdict(list)
    for r in lines:
        by_stage[r["stage"]].append(core_seconds(r))
    total = sum(map(sum, by_stage.values()))
    out = [
        "| stage | jobs | core-hours |",
        "|---|---|---|",
        *(f"| {s} | {len(v)} | {_h(sum(v))} |" for s, v in sorted(by_stage.items())),
        f"| all | {len(lines)} | {_h(total)} |",
        "",
        f"On {cores} cores kept busy, that is at least {_h(total / cores)} h of wall time "
        "(the jobs wait for each other, so the real span is longer).",
        "",
        "| plan | task | method | train core-h | train steps | eval core-h | episodes |",
        "|---|---|---|---|---|---|---|",
    ]
    cells: dict[tuple, dict] = defaultdict(dict)
    for r in lines:
        if r.get("method") and r["stage"] in ("train", "eval"):
            cells[(r["plan"], r["task"], r["method"])].setdefault(r["stage"], []).append(r)
    for (plan, task, method), st in sorted(cells.items()):
        tr, ev = st.get("train", []), st.get("eval", [])
        steps = sum(int(r.get("steps") or 0) for r in tr)
        eps = sum(int(r.get("episodes") or 0) for r in ev)
        out.append(
            f"| {plan} | {task} | {method} | {_h(sum(map(core_seconds, tr))) if tr else '-'} | "
            f"{steps or '-'} | {_h(sum(map(core_seconds, ev))) if ev else '-'} | {eps or '-'} |"
        )
    shared = [r for r in lines if not r.get("method")]
    if shared:
        out += [
            "",
            "Shared per task (collect, reconstructor finetune): "
            + ", ".join(
                f"{t} {_h(sum(core_seconds(r) for r in shared if r['task'] == t))}"
                for t in dict.fromkeys(r["task"] for r in shared)
            )
            + " core-hours.",
        ]
    out += [
        "",
        "Core-hours are the jobs' own step and episode times summed over every attempt (a training resumed on "
        "another day counts whole): the CPU seconds they used where they recorded it, else their wall time, each "
        "training step at the threads it held, which with more processes than cores includes the wait for a "
        f"core. {sum(r.get('core_measure') == 'cpu' for r in lines)} of these {len(lines)} jobs recorded their "
        "CPU seconds.",
    ]
    return "\n".join(out) + "\n"


def episode_throughput(results_root: str | os.PathLike) -> list[dict]:
    """Per committed eval cell: episodes per hour of one core, overall and for successes and failures apart
    (a failure runs to the task's step limit), with the median episode seconds, from its episodes.jsonl.

    `measure` says which seconds: "cpu" where every episode recorded its CPU seconds (what one core spends,
    whatever else shared the machine), else "wall" (which a busy machine inflates)."""
    rows = []
    for ep in sorted(Path(results_root).rglob("episodes.jsonl")):
        eps = _episodes(ep.parent)
        if not eps:
            continue
        res = (
            json.loads((ep.parent / "results.json").read_text())
            if (ep.parent / "results.json").exists()
            else {}
        )
        key = "cpu_s" if all("cpu_s" in e for e in eps) else "wall_s"
        row = {
            "cell": ep.parent.relative_to(results_root).as_posix(),
            "task": res.get("task"),
            "n": len(eps),
            "measure": key.removesuffix("_s"),
        }
        for name, sel in (
            ("all", eps),
            ("success", [e for e in eps if e.get("success")]),
            ("failure", [e for e in eps if not e.get("success")]),
        ):
            secs = [float(e[key]) for e in sel]
            row[name] = {
                "episodes": len(secs),
                "per_hour": round(3600 * len(secs) / sum(secs), 1) if secs else None,
                "median_s": round(statistics.median(secs), 2) if secs else None,
            }
        rows.append(row)
    return rows
