"""Expert success table: every task's expert over seeds (default 0-49), no rendering, with mean episode
length next to RoboFactory's. Usage: python benchmarks/expert_success.py [--seeds 0:50] [--tasks A,B]."""

from __future__ import annotations

import argparse
import json
import sys

from gaudp.experts.solutions import tasks_with_solutions
from gaudp.experts.survey import survey
from gaudp.sim import TASKS


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", default="0:50", help="start:stop seed range")
    ap.add_argument("--tasks", default=",".join(tasks_with_solutions()))
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    a, b = (int(x) for x in args.seeds.split(":"))
    rows = []
    print("| task | success | mean length (min-max) | RoboFactory length | s/episode | failures |")
    print("|---|---|---|---|---|---|")
    for task in args.tasks.split(","):
        r = survey(task, range(a, b))
        lo, hi = (min(r.lengths), max(r.lengths)) if r.lengths else (0, 0)
        fails = ", ".join(f"{s}: {why}" for s, why in r.failures.items()) or "-"
        print(
            f"| {task} | {r.successes}/{len(r.seeds)} | {r.mean_length:.0f} ({lo}-{hi}) | "
            f"{TASKS[task].robofactory_length} | {r.seconds / len(r.seeds):.2f} | {fails} |",
            flush=True,
        )
        rows.append(
            {
                "task": task,
                "successes": r.successes,
                "seeds": len(r.seeds),
                "lengths": r.lengths,
                "failures": r.failures,
                "seconds": r.seconds,
            }
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0 if all(r["successes"] >= 0.95 * r["seeds"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
