"""Parity with gsplat: the project's torch rasterizer and gsplat's CUDA rasterizer render the same small random
scene to the same image and alpha (runs only where CUDA and gsplat exist; benchmarks/splat_cuda_parity.py
reports the full comparison, gradients and timings included).

Tolerance: mean absolute difference <= 5e-3 and max <= 5e-2 for rgb and alpha. The two differ by design only
at the fringes: gsplat also composites a Gaussian beyond our 3-sigma cut (alpha there is at most
opacity * exp(-4.5) ~ 0.011 per Gaussian) and, up to gsplat 1.5.3, clamps alpha at 0.999 instead of 0.99 (not
reached here: opacities stay <= 0.95). Expected values are ~1e-3 mean and ~1e-2 max.
"""

from __future__ import annotations

import pytest
import torch

from gaudp.splat import rasterize
from gaudp.splat.gsplat_backend import available as gsplat_available
from gaudp.splat.scenes import random_gaussians, ring_cameras

W, H = 64, 48
MEAN_TOL, MAX_TOL = 5e-3, 5e-2

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(
        not torch.cuda.is_available(), reason="needs a CUDA GPU (torch.cuda.is_available() is False)"
    ),
    pytest.mark.skipif(not gsplat_available(), reason="needs gsplat: pip install 'gaudp-workbench[cuda]'"),
]


def test_torch_backend_matches_gsplat_image_and_alpha():
    g = random_gaussians(300, torch.Generator().manual_seed(0), batch=2).to("cuda")
    cams = ring_cameras(3, W, H)
    bg = torch.tensor([0.2, 0.4, 0.6], device="cuda")
    ours = rasterize(g, cams, W, H, background=bg, backend="torch")
    ref = rasterize(g, cams, W, H, background=bg, backend="gsplat")
    assert ours.info["backend"] == "torch" and ref.info["backend"] == "gsplat"
    assert ours.rgb.shape == ref.rgb.shape == (2, 3, H, W, 3) and ours.alpha.shape == ref.alpha.shape == (
        2,
        3,
        H,
        W,
    )
    assert (
        float(ref.alpha.max()) > 0.5 and float((ref.alpha > 0.01).float().mean()) > 0.05
    )  # a non-empty scene
    for name in ("rgb", "alpha"):
        d = (getattr(ours, name) - getattr(ref, name)).abs()
        assert float(d.mean()) <= MEAN_TOL and float(d.max()) <= MAX_TOL, (
            name,
            float(d.mean()),
            float(d.max()),
        )


def test_auto_picks_gsplat_for_cuda_tensors():
    g = random_gaussians(5, torch.Generator().manual_seed(0)).to("cuda")
    assert rasterize(g, ring_cameras(1, 8, 6), 8, 6).info["backend"] == "gsplat"
