"""Stage throughput of an experiment's real runs: training steps per second per method and arm count, and
evaluation episodes per hour per task, successes and failures apart (a failure runs to the task's step
limit, so failures set the eval budget).

It reads what the runner committed (results/<plan>/ledger.jsonl and each cell's episodes.jsonl), so the
numbers are the runs' own, taken on whatever machine ran them and under whatever load it had: compare the
medians within one table, not against another machine's.

    .venv/bin/python benchmarks/stage_throughput.py [results/cpu-main ...] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._report import write_report  # noqa: E402
from gaudp.experiments.ledger import episode_throughput, read_ledgers, threads_of  # noqa: E402
from gaudp.sim import TASKS  # noqa: E402


def train_rates(dirs: list[Path]) -> dict[tuple[str, int, str], list[float]]:
    """(method, arm count, measure) -> steps/s of one core for each finished training whose ledger line records
    its steps: over its steps' CPU seconds where it counted them (measure "cpu", whatever shared the machine),
    else over its steps' wall seconds times the threads it held ("wall", which a busy machine stretches)."""
    rates: dict[tuple[str, int, str], list[float]] = defaultdict(list)
    for d in dirs:
        for r in read_ledgers(d):
            if r["stage"] != "train" or not r.get("steps"):
                continue
            if r.get("core_measure") == "cpu":
                measure, secs = "cpu", r.get("core_s")
            else:
                measure, secs = "wall", r.get("core_s") or float(r.get("work_s") or 0.0) * threads_of(r)
            if secs:
                rates[(r["method"], TASKS[r["task"]].num_arms, measure)].append(r["steps"] / secs)
    return rates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="*", type=Path, default=[Path("results/cpu-main")])
    ap.add_argument("--out", type=Path, default=None, help="also write the tables as JSON")
    args = ap.parse_args()
    rates = train_rates(args.dirs)
    print(
        "training (steps/s of one core; median over runs; cpu: over CPU seconds, wall: over wall seconds x threads)"
    )
    print(f"{'method':18s} {'arms':>4s} {'measure':>7s} {'runs':>4s} {'steps/s':>8s}")
    train_rows = []
    for (method, arms, measure), v in sorted(rates.items()):
        rate = statistics.median(v)
        train_rows.append(
            {"method": method, "arms": arms, "measure": measure, "runs": len(v), "steps_per_s": rate}
        )
        print(f"{method:18s} {arms:4d} {measure:>7s} {len(v):4d} {rate:8.3f}")
    print("\nevaluation (episodes per hour of one core; median seconds per episode)")
    print(
        f"{'cell':48s} {'measure':>7s} {'n':>4s} {'all/h':>7s} {'success/h':>10s} {'med s':>6s} "
        f"{'failure/h':>10s} {'med s':>6s}"
    )
    eval_rows = []
    for d in args.dirs:
        for row in episode_throughput(d):
            row["cell"] = f"{d.name}/{row['cell']}"
            eval_rows.append(row)
            s, f = row["success"], row["failure"]
            print(
                f"{row['cell']:48s} {row['measure']:>7s} {row['n']:4d} {row['all']['per_hour'] or 0:7.1f} "
                f"{s['per_hour'] or 0:10.1f} {s['median_s'] or 0:6.1f} {f['per_hour'] or 0:10.1f} {f['median_s'] or 0:6.1f}"
            )
    if args.out:
        write_report(args.out, {"train": train_rows, "eval": eval_rows})
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
