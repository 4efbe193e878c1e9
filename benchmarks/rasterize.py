"""Rasterizer speed and memory: the numba backend (CPU default) and the torch backend (tuned eager, optionally
compiled, autograd compositing) vs the dense baseline, in one run.

Scenes are pixel-aligned reconstructor-like fields (one Gaussian per source pixel, ~0.5 px std-dev footprint
on a ground plane + sphere): 2 source views of 96x128 = 24,576 Gaussians ("25k"), 4 views = 49,152 ("50k"),
rendered into 2 or 4 views of 96x128; plus the reconstructor's training render (cpu preset:
batch 2, 3 context views of 48x64 -> 3 views, and batch 1 at 96x128). Each (config, backend) runs in its own
process so peak RSS is its own. Judge by "cpu s" (process CPU time, 1 torch thread by default): the machine
is shared and wall time follows its load.
The dense baseline costs O(pixels x Gaussians); at these sizes it is timed on a band of image rows and scaled
by H / rows (its cost is exactly linear in the number of pixels), which the table marks.

    .venv/bin/python benchmarks/rasterize.py [--repeats 5] [--quick] [--compile] [--threads 1]
Goal: forward+backward of 50k Gaussians into 4 views of 96x128 in <= 0.3 s on the 2-core CPU.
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

# (label, batch, source views, rendered views, width, height)
GOAL_CASES = [
    ("goal", 1, 2, 2, 128, 96),
    ("goal", 1, 2, 4, 128, 96),
    ("goal", 1, 4, 2, 128, 96),
    ("goal", 1, 4, 4, 128, 96),
]
RECON = [("recon", 2, 3, 3, 64, 48), ("recon", 1, 3, 3, 128, 96)]


def _scene(batch: int, src_views: int, views: int, W: int, H: int, seed: int = 0):
    import torch

    from gaudp.splat.scenes import pixel_aligned_gaussians, ring_cameras
    from gaudp.types import Gaussians

    gs = [
        pixel_aligned_gaussians(
            ring_cameras(src_views, W, H), torch.Generator().manual_seed(seed + b)
        ).flatten(1)
        for b in range(batch)
    ]
    g = Gaussians(**{k: torch.cat([x.as_dict()[k] for x in gs]) for k in gs[0].as_dict()})
    return g, ring_cameras(views, W, H)


def _child(cfg: tuple, backend: str, repeats: int, rows: int, threads: int) -> dict:
    import torch

    if threads > 0:
        torch.set_num_threads(threads)

    from gaudp.splat import fuse, rasterize
    from gaudp.types import Camera, Gaussians

    _label, batch, src_views, views, W, H = cfg
    g, cams = _scene(batch, src_views, views, W, H)
    height = H
    if rows < H:  # a band of rows through the image centre: same K with the principal point shifted
        K = cams.K.clone()
        y0 = (H - rows) // 2
        K[:, 1, 2] -= y0
        cams = Camera(K=K, world_from_cam=cams.world_from_cam, width=W, height=rows)
        height = rows
    name, ag = (backend, False) if backend != "torch-autograd" else ("torch", True)
    fuse.set_compile(backend == "torch-compiled")
    name = "torch" if backend == "torch-compiled" else name

    def leaves():
        return {k: v.clone().requires_grad_(True) for k, v in g.as_dict().items()}

    def fwd(p):
        return rasterize(Gaussians(**p), cams, W, height, backend=name, autograd_composite=ag)

    def loss(out):
        return out.rgb.sum() + 0.1 * (out.depth * out.alpha).sum() + out.alpha.sum()

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    p = leaves()
    t0 = time.perf_counter()
    out = fwd(p)
    loss(out).backward()
    first_s = time.perf_counter() - t0  # includes the one-off compile for torch-compiled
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
        "cfg": f"{batch}x{W}x{H}",
        "first_s": first_s,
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


def _ratio(base: float, this: float) -> str:
    return "-" if base != base else f"{base / this:.1f}x"  # NaN: baseline not run


def _run(cfg: tuple, backend: str, repeats: int, rows: int, threads: int) -> dict:
    spec = ",".join(map(str, cfg))
    cmd = [sys.executable, __file__, "--child", f"{spec},{backend},{repeats},{rows},{threads}"]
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
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0 = torch's default)")
    ap.add_argument("--compile", action="store_true", help="also time the torch.compile'd kernels")
    ap.add_argument("--no-dense", action="store_true", help="skip the (slow) dense baseline")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        f = args.child.split(",")
        cfg = (f[0], *map(int, f[1:6]))
        print(json.dumps(_child(cfg, f[6], int(f[7]), int(f[8]), int(f[9]))))
        return
    configs = [GOAL_CASES[-1], RECON[0]] if args.quick else GOAL_CASES + RECON
    backends = ["numba", "torch", *(["torch-compiled"] if args.compile else []), "torch-autograd"]
    backends += [] if args.no_dense else ["dense"]
    print(
        f"rasterize benchmark: load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs, "
        f"{args.threads or 'default'} torch thread(s)"
    )
    print(
        f"{'case':>6} {'BxWxH':>9} {'N':>6} {'V':>2} {'backend':>15} {'rows':>4} {'fwd s':>7} "
        f"{'fwd+bwd s':>9} {'cpu s':>6} {'1st s':>6} {'peak MB':>7} {'pairs':>8} {'dense/this':>10}"
    )
    for cfg in configs:
        rows = {}
        for backend in backends:
            reps = args.repeats if backend != "dense" else 1
            band = cfg[5] if backend != "dense" else args.dense_rows
            rows[backend] = _run(cfg, backend, reps, band, args.threads)
        dense = rows["dense"]["fwdbwd_cpu_s"] if "dense" in rows else float("nan")
        for backend, r in rows.items():
            c = r["fwdbwd_cpu_s"]
            print(
                f"{cfg[0]:>6} {r['cfg']:>9} {r['n']:>6} {r['views']:>2} {backend:>15} {r['rows']:>4} "
                f"{r['fwd_s']:>7.3f} {r['fwdbwd_s']:>9.3f} {c:>6.3f} {r['first_s']:>6.1f} "
                f"{r['peak_mb']:>7.0f} {str(r['pairs'] or '-'):>8} {_ratio(dense, c):>10}"
            )
    print("N = Gaussians per batch element; ratios use cpu s (process CPU time of fwd+bwd, median).")
    print("dense rows < H: timed on that band of rows and scaled by H/rows; peak MB is for that band.")
    print("1st s = wall time of the first fwd+bwd (for torch-compiled: the one-off compile).")
    print("goal: 50k Gaussians -> 4 views of 96x128 fwd+bwd <= 0.3 s (the CPU default, numba)")


if __name__ == "__main__":
    main()
