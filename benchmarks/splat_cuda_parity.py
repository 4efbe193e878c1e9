"""CUDA parity check: our torch backend vs gsplat on the same scenes (run on a machine with a GPU and gsplat).

Reports max / mean absolute differences of rgb, depth and alpha, the cosine similarity of the gradients of a
random linear loss for every Gaussian parameter, and forward+backward times. Expected differences: gsplat
composites every Gaussian listed for a 16x16 tile (also beyond our 3-sigma cut where alpha >= 1/255) and
gsplat <= 1.5.3 clamps alpha at 0.999 (ours 0.99), so mean errors should be ~1e-3 and max errors can reach
~1e-2 at the fringes of bright Gaussians. Also checks that our torch backend gives the same images on CUDA
and CPU, and that the numba CPU backend gives the torch backend's CUDA images (max error <= 1e-4 each).

    .venv/bin/python benchmarks/splat_cuda_parity.py [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from gaudp.splat import rasterize  # noqa: E402
from gaudp.splat.gsplat_backend import available  # noqa: E402
from gaudp.splat.scenes import pixel_aligned_gaussians, random_gaussians, ring_cameras  # noqa: E402
from gaudp.types import Gaussians  # noqa: E402

NAMES = ("means", "quats", "scales", "opacities", "colors")


def _render(g: Gaussians, cams, W, H, backend, wts):
    p = {n: getattr(g, n).clone().requires_grad_(True) for n in NAMES}
    torch.cuda.synchronize() if g.means.is_cuda else None
    t0 = time.perf_counter()
    out = rasterize(Gaussians(**p), cams, W, H, backend=backend)
    loss = (
        torch.cat([out.rgb, out.depth[..., None] * out.alpha[..., None], out.alpha[..., None]], -1) * wts
    ).sum()
    loss.backward()
    torch.cuda.synchronize() if g.means.is_cuda else None
    return out, {n: t.grad for n, t in p.items()}, time.perf_counter() - t0


def _compare(name: str, g: Gaussians, cams, W: int, H: int, seed: int) -> bool:
    dev = torch.device("cuda")
    g = g.to(dev)
    cams = cams.to_torch(dev)
    V = cams.K.shape[0]
    wts = torch.rand(g.means.shape[0], V, H, W, 5, generator=torch.Generator().manual_seed(seed)).to(dev)
    for _ in range(2):  # warm-up (CUDA context, gsplat JIT)
        a, ga, ta = _render(g, cams, W, H, "torch", wts)
        b, gb, tb = _render(g, cams, W, H, "gsplat", wts)
    print(f"== {name}: N={g.means.shape[1]} V={V} {W}x{H}  torch {ta * 1e3:.1f} ms  gsplat {tb * 1e3:.1f} ms")
    for key in ("rgb", "depth", "alpha"):
        x, y = getattr(a, key), getattr(b, key)
        mask = (
            (a.alpha > 0.5) & (b.alpha > 0.5)
            if key == "depth"
            else torch.ones_like(a.alpha, dtype=torch.bool)
        )
        mask = mask[..., None].expand_as(x) if x.dim() == 5 else mask
        d = (x - y)[mask].abs()
        print(f"   {key:6s} max {d.max().item():.2e}  mean {d.mean().item():.2e}")
    for n in NAMES:
        cos = torch.nn.functional.cosine_similarity(ga[n].flatten(), gb[n].flatten(), dim=0).item()
        print(f"   grad {n:9s} cosine {cos:.4f}")
    cpu, _, tc = _render(g.to("cpu"), cams.to_torch("cpu"), W, H, "torch", wts.cpu())
    err = max((getattr(a, k).cpu() - getattr(cpu, k)).abs().max().item() for k in ("rgb", "alpha"))
    print(f"   torch backend CUDA vs CPU max {err:.2e} (CPU {tc * 1e3:.0f} ms)")
    nb, _, tn = _render(g.to("cpu"), cams.to_torch("cpu"), W, H, "numba", wts.cpu())
    err_nb = max((getattr(a, k).cpu() - getattr(nb, k)).abs().max().item() for k in ("rgb", "alpha"))
    print(f"   numba (CPU) vs torch backend (CUDA) max {err_nb:.2e} (numba {tn * 1e3:.0f} ms)")
    return err <= 1e-4 and err_nb <= 1e-4


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if not torch.cuda.is_available() or not available():
        print("splat_cuda_parity: needs a CUDA GPU and `pip install gsplat`; not run")
        return
    import gsplat

    print(f"gsplat {gsplat.__version__}, torch {torch.__version__}, {torch.cuda.get_device_name()}")
    ok = True
    W, H = 128, 96
    ok &= _compare(
        "random cloud",
        random_gaussians(2000, torch.Generator().manual_seed(args.seed), batch=2),
        ring_cameras(2, W, H),
        W,
        H,
        args.seed,
    )
    cams = ring_cameras(4, W, H)
    ok &= _compare(
        "pixel-aligned 50k",
        pixel_aligned_gaussians(cams, torch.Generator().manual_seed(args.seed)).flatten(1),
        cams,
        W,
        H,
        args.seed,
    )
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
