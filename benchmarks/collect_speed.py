"""Collection speed: episodes per hour for TwoRobotsStackCube-rf at the `fast` profile, two-pass (plan without a
renderer, re-render saved states) against one-pass (render while planning) on the same seeds in the same run,
with the share of time in planning, physics, rendering and storing. Goal: 50 demos <= 1 h on a 2-core machine.

Usage: python benchmarks/collect_speed.py [--episodes 3] [--task TwoRobotsStackCube-rf] [--profile fast]
"""

from __future__ import annotations

import argparse
import tempfile
import time

from gaudp.data.store import EpisodeStore
from gaudp.experts.collect import CollectConfig, _Worker, store_spec


def measure(task: str, profile: str, seeds: list[int], two_pass: bool) -> dict[str, float]:
    cfg = CollectConfig(task=task, episodes=len(seeds), profile=profile, two_pass=two_pass)
    t = time.perf_counter()
    worker = _Worker(cfg)
    setup = time.perf_counter() - t
    tot = {"plan_s": 0.0, "physics_s": 0.0, "render_s": 0.0, "store_s": 0.0, "other_s": 0.0}
    wall, ok, steps = 0.0, 0, 0
    with tempfile.TemporaryDirectory() as d:
        store = EpisodeStore.create_or_open(d, store_spec(task, profile))
        for s in seeds:
            t0 = time.perf_counter()
            run, ep = worker.episode(s)
            t1 = time.perf_counter()
            if ep is not None:
                store.write_episode(ep)
                ok += 1
                steps += run.length
            t2 = time.perf_counter()
            tm = run.timings
            tot["plan_s"] += tm["plan_s"]
            tot["physics_s"] += tm["physics_s"]
            tot["render_s"] += tm["render_s"]
            tot["store_s"] += t2 - t1
            tot["other_s"] += (t1 - t0) - tm["plan_s"] - tm["physics_s"] - tm["render_s"]
            wall += t2 - t0
    return {"wall_s": wall, "setup_s": setup, "ok": ok, "steps": steps, **tot}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--task", default="TwoRobotsStackCube-rf")
    ap.add_argument("--profile", default="fast")
    args = ap.parse_args()
    seeds = list(range(args.episodes))
    rows = {}
    for name, two_pass in (("one-pass (baseline)", False), ("two-pass", True)):
        r = measure(args.task, args.profile, seeds, two_pass)
        rows[name] = r
        per_ep = r["wall_s"] / max(len(seeds), 1)
        shares = {
            k: 100 * r[k] / r["wall_s"] for k in ("plan_s", "physics_s", "render_s", "store_s", "other_s")
        }
        print(
            f"{name:>20}: {3600 / per_ep:6.1f} episodes/h ({per_ep:.1f} s/episode, {r['ok']}/{len(seeds)} ok, "
            f"{r['steps'] / max(r['ok'], 1):.0f} steps, env setup {r['setup_s']:.1f} s); time share: "
            + ", ".join(f"{k[:-2]} {v:.0f}%" for k, v in shares.items()),
            flush=True,
        )
    base, new = rows["one-pass (baseline)"], rows["two-pass"]
    ratio = base["wall_s"] / new["wall_s"]
    t50 = 50 * new["wall_s"] / len(seeds) / 60
    print(
        f"two-pass / one-pass speed ratio: {ratio:.2f}x; 50 demos with one worker ~ {t50:.0f} min "
        f"({'meets' if t50 <= 60 else 'misses'} the 1 h goal)"
    )


if __name__ == "__main__":
    main()
