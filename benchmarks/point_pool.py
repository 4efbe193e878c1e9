"""Training step of the point-cloud policies with the max-pool's autograd on the winning points only, against
plain autograd over every point (gaudp.policy.point_pool), in one run.

The two take turns for every timed step, so load on a shared machine hits them alike; prints the median step
of each and their ratio, and the mean number of distinct winning points per cloud. Random clouds (the
trainer's cached ones are the same shape) at the preset's sizes, batch 32, one thread.
Goal: DP3 (XYZ+RGB) and 3D Dense Policy steps >= 1.6x faster, DP3 (XYZ) >= 1.8x.
Usage: .venv/bin/python benchmarks/point_pool.py [--preset cpu] [--methods dp3,dp3/xyzrgb,dense3d] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from policy_speed import make_batch  # noqa: E402

from gaudp.policy import build_policy, encoders, make_policy_config, point_pool  # noqa: E402
from gaudp.policy.diffusion import flush_denormals  # noqa: E402
from gaudp.variants import variant_named  # noqa: E402

POOLS = {"every point": point_pool.max_over_points_reference, "winners only": point_pool.max_over_points}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--methods", default="dp3,dp3/xyzrgb,dense3d")
    ap.add_argument("--arms", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    flush_denormals()
    for name in args.methods.split(","):
        v = variant_named(name)
        torch.manual_seed(0)
        cfg = make_policy_config(v.kind, args.preset, args.arms, v.ablation)
        policy = build_policy(cfg, None)
        batch = make_batch(cfg, args.batch_size, "cpu")
        policy.fit_normalizer([batch])
        with torch.no_grad():
            batch = {**batch, **policy.derived_inputs(batch)}  # the trainer's per-frame cache
        policy.train()
        opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
        times: dict[str, list[float]] = {k: [] for k in POOLS}
        for rep in range(args.repeats + 1):  # the first round is a warm-up
            for label, pool in POOLS.items():
                encoders.max_over_points = pool
                t0 = time.perf_counter()
                loss, _ = policy.compute_loss(batch, torch.Generator().manual_seed(0))
                opt.zero_grad()
                loss.backward()
                opt.step()
                if rep:
                    times[label].append(time.perf_counter() - t0)
        encoders.max_over_points = point_pool.max_over_points
        with torch.no_grad():
            raw = policy.raw_points(batch)  # the encoder's input, as `encode` builds it
            pts = torch.cat([policy.normalizer.normalize("points", raw[..., :3]), raw[..., 3:]], -1)
            pts = pts.flatten(0, -3)
            winners = policy.encoder.points.mlp(pts).argmax(dim=1)
        distinct = statistics.mean(torch.unique(w).numel() for w in winners)
        old, new = (statistics.median(times[k]) for k in POOLS)
        print(
            f"{name:11s} step: every point {old:.3f} s, winners only {new:.3f} s ({old / new:.2f}x); "
            f"{distinct:.0f} of {pts.shape[1]} points win a channel",
            flush=True,
        )


if __name__ == "__main__":
    main()
