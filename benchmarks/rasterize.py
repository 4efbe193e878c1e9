"""Rasterizer speed and memory: torch backend (hand-written and autograd compositing) vs the dense baseline.

Scenes are pixel-aligned reconstructor-like fields (one Gaussian per source pixel, ~0.5 px std-dev footprint
on a ground plane + sphere): 2 source views of 96x128 = 24,576 Gaussians ("25k"), 4 views = 49,152 ("50k"),
rendered into 2 or 4 views of 96x128. Each (config, backend) runs in its own process so peak RSS is its own.
The dense baseline costs O(pixels x Gaussians); at these sizes it is timed on a band of image rows and scaled
by H / rows (its cost is exactly linear in the number of pixels), which the table marks.

    .venv/bin/python benchmarks/rasterize.py [--repeats 5] [--quick]
Goal (issue 4): forward+backward of 50k Gaussians into 4 views of 96x128 in <= 0.3 s on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

W, H = 128, 96
CONFIGS = [(2, 2), (2, 4), (4, 2), (4, 4)]  # (source views -> 25k / 50k Gaussians, rendered views)


def _scene(src_views: int, views: int, seed: int = 0):
    import torch

    from gaudp.splat.scenes import pixel_aligned_gaussians, ring_cameras

    g = pixel_aligned_gaussians(
        ring_cameras(src_views, W, H), torch.Generator().manual_seed(seed), footprint=0.5
    )
    return g.flatten(1), ring_cameras(views, W, H)


def _child(src_views: int, views: int, backend: str, repeats: int, rows: int, threads: int) -> dict:
    import torch

    if threads > 0:
        torch.set_num_threads(threads)

    from gaudp.splat import rasterize
    from gaudp.types import Camera, Gaussians

    g, cams = _scene(src_views, views)
    height = H
    if rows < H:  # a band of rows through the image centre: same K with the principal point shifted
        K = cams.K.clone()
        y0 = (H - rows) // 2
        K[:, 1, 2] -= y0
        cams = Camera(K=K, world_from_cam=cams.world_from_cam, width=W, height=rows)
        height = rows
    name, ag = (backend, False) if backend != "torch-autograd" else ("torch", True)

    def leaves():
        return {k: v.clone().requires_grad_(True) for k, v in g.as_dict().items()}

    def fwd(p):
        return rasterize(Gaussians(**p), cams, W, height, backend=name, autograd_composite=ag)

    def loss(out):
        return out.rgb.sum() + 0.1 * (out.depth * out.alpha).sum() + out.alpha.sum()

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    p = leaves()
    out = fwd(p)
    loss(out).backward()
    peak_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    info = dict(out.info)
    t_f, t_fb, c_fb = [], [], []
    for _ in range(repeats):
        p = leaves()
        t0 = time.perf_counter()
        with torch.no_grad():
            fwd(p)
        t1, c1 = time.perf_counter(), time.process_time()
        out = fwd(p)
        loss(out).backward()
        t2, c2 = time.perf_counter(), time.process_time()
        t_f.append(t1 - t0)
        t_fb.append(t2 - t1)
        c_fb.append(c2 - c1)
    scale = H / height
    return {
        "n": int(g.means.shape[1]),
        "views": views,
        "backend": backend,
        "rows": height,
        "fwd_s": statistics.median(t_f) * scale,
        "fwdbwd_s": statistics.median(t_fb) * scale,
        "fwdbwd_cpu_s": statistics.median(c_fb) * scale,
        "peak_mb": peak_mb,
        "pairs": info.get("num_pairs"),
        "threads": torch.get_num_threads(),
    }


def _run(src_views: int, views: int, backend: str, repeats: int, rows: int, threads: int) -> dict:
    cmd = [sys.executable, __file__, "--child", f"{src_views},{views},{backend},{repeats},{rows},{threads}"]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"benchmark child failed: {' '.join(cmd)}\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--repeats", type=int, default=5, help="timed runs per (config, backend); the median is shown"
    )
    ap.add_argument("--dense-rows", type=int, default=4, help="image rows the dense baseline is timed on")
    ap.add_argument("--quick", action="store_true", help="only 50k Gaussians into 4 views")
    ap.add_argument(
        "--threads",
        type=int,
        default=0,
        help="torch threads (0 = torch's default); on a shared, loaded machine 1 is often faster",
    )
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        s, v, b, r, rows, th = args.child.split(",")
        print(json.dumps(_child(int(s), int(v), b, int(r), int(rows), int(th))))
        return
    configs = [(4, 4)] if args.quick else CONFIGS
    print(f"rasterize benchmark: {W}x{H}, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(
        f"{'N':>6} {'V':>2} {'thr':>3} {'backend':>15} {'rows':>4} {'fwd s':>8} "
        f"{'fwd+bwd s':>10} {'cpu s':>7} "
        f"{'peak MB':>8} "
        f"{'pairs':>9} {'dense/this':>10}"
    )
    for src, views in configs:
        rows = {}
        for backend in ("torch", "torch-autograd", "dense"):
            reps = args.repeats if backend != "dense" else 1
            band = H if backend != "dense" else args.dense_rows
            rows[backend] = _run(src, views, backend, reps, band, args.threads)
        dense = rows["dense"]["fwdbwd_s"]
        for backend, r in rows.items():
            ratio = dense / r["fwdbwd_s"]
            print(
                f"{r['n']:>6} {r['views']:>2} {r['threads']:>3} {backend:>15} {r['rows']:>4} "
                f"{r['fwd_s']:>8.3f} "
                f"{r['fwdbwd_s']:>10.3f} {r['fwdbwd_cpu_s']:>7.3f} "
                f"{r['peak_mb']:>8.0f} {str(r['pairs'] or '-'):>9} {ratio:>9.1f}x"
            )
    print("dense rows < 96: timed on that band of rows and scaled by 96/rows; peak MB is for that band.")
    print("cpu s = process CPU time of fwd+bwd (all threads): what it needs on idle cores.")
    print("goal: 50k Gaussians -> 4 views fwd+bwd <= 0.3 s (torch backend)")


if __name__ == "__main__":
    main()
