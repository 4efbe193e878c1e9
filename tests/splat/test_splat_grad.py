"""Gradients: float64 gradcheck through every backend, and hand-written vs autograd compositing."""

from __future__ import annotations

import pytest
import torch

from gaudp.splat import rasterize
from gaudp.splat.scenes import random_gaussians, ring_cameras
from gaudp.types import Gaussians

NAMES = ("means", "quats", "scales", "opacities", "colors")


def _scene(seed: int, n: int, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    g = random_gaussians(n, gen, scale_range=(0.08, 0.2), dtype=dtype)
    # keep opacities away from the 0.99 clamp and alpha threshold kinks for finite differences
    g.opacities = 0.2 + 0.5 * g.opacities
    return g


@pytest.mark.parametrize("backend", ["numba", "torch", "dense"])
def test_gradcheck_all_parameters(backend):
    W, H = 9, 7
    cams = ring_cameras(2, W, H, radius=1.6, dtype=torch.float64)
    g0 = _scene(0, 4)
    bg = torch.tensor([0.3, 0.2, 0.1], dtype=torch.float64)
    wts = torch.rand(1, 2, H, W, 5, generator=torch.Generator().manual_seed(9), dtype=torch.float64)

    def f(*tensors):
        out = rasterize(Gaussians(*tensors), cams, W, H, background=bg, backend=backend)
        stack = torch.cat([out.rgb, out.depth[..., None], out.alpha[..., None]], -1)
        return (stack * wts).sum(dim=(0, 1, 4))  # (H, W): many outputs, each mixing rgb, depth, alpha

    inputs = tuple(getattr(g0, n).clone().requires_grad_(True) for n in NAMES)
    out = rasterize(Gaussians(*inputs), cams, W, H, backend=backend)
    assert out.alpha.max() > 0.3
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


def test_handwritten_backward_matches_autograd_float32():
    W, H = 32, 24
    cams = ring_cameras(3, W, H)
    g0 = random_gaussians(300, torch.Generator().manual_seed(1), scale_range=(0.01, 0.1))
    w = torch.rand(1, 3, H, W, 5, generator=torch.Generator().manual_seed(2))

    def grads(autograd_composite: bool):
        p = {n: getattr(g0, n).clone().requires_grad_(True) for n in NAMES}
        out = rasterize(
            Gaussians(**p),
            cams,
            W,
            H,
            background=torch.tensor([1.0, 1.0, 1.0]),
            autograd_composite=autograd_composite,
        )
        stack = torch.cat([out.rgb, out.depth[..., None] * out.alpha[..., None], out.alpha[..., None]], -1)
        (stack * w).sum().backward()
        return {n: t.grad for n, t in p.items()}

    a, b = grads(False), grads(True)
    for n in NAMES:
        scale = b[n].abs().max()
        assert scale > 0, n
        assert (a[n] - b[n]).abs().max() <= 1e-4 * scale + 1e-6, n
