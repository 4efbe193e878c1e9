"""The tuned torch backend against its frozen first version, the exact float decode, and compiled kernels."""

from __future__ import annotations

import pytest
import torch

from gaudp.splat import fuse, rasterize
from gaudp.splat.pairs import MAX_CANDIDATES, _box_sizes, split_flat_index
from gaudp.splat.scenes import pixel_aligned_gaussians, ring_cameras
from gaudp.types import Gaussians

W, H = 32, 24


def _render_and_grads(g: Gaussians, cams, fn):
    p = {k: v.clone().requires_grad_(True) for k, v in g.as_dict().items()}
    rgb, depth, alpha = fn(Gaussians(**p))
    w = torch.linspace(0.5, 1.5, rgb.numel()).reshape(rgb.shape)
    (rgb * w).sum().backward(retain_graph=True)
    ((depth * alpha).sum() * 0.1 + alpha.sum()).backward()
    return (rgb, depth, alpha), {k: v.grad for k, v in p.items()}


def _torch(cams):
    def fn(g):
        o = rasterize(g, cams, W, H, backend="torch")
        return o.rgb, o.depth, o.alpha

    return fn


def test_float_row_cell_decode_is_exact():
    # build_pairs splits flat window indices into (Gaussian, cell) with float32 arithmetic; the rounding
    # error grows with the index, so check the top 2^16 indices of a full chunk (and the first 2^12).
    for s in _box_sizes(320):
        cells = s * s
        top = (MAX_CANDIDATES // cells) * cells
        flat = torch.cat([torch.arange(min(top, 1 << 12)), torch.arange(max(0, top - (1 << 16)), top)])
        rows, cell = split_flat_index(flat, cells)
        assert torch.equal(rows, flat // cells), s
        assert torch.equal(cell, flat % cells), s


@pytest.mark.slow
def test_compiled_kernels_match_eager():
    gen = torch.Generator().manual_seed(5)
    cams = ring_cameras(2, W, H)
    g = pixel_aligned_gaussians(ring_cameras(2, W, H), gen).flatten(1)
    out_e, grad_e = _render_and_grads(g, cams, _torch(cams))
    fuse.set_compile(True)
    try:
        out_c, grad_c = _render_and_grads(g, cams, _torch(cams))
        assert not fuse._broken, fuse._broken  # every kernel really ran compiled
    finally:
        fuse.set_compile(False)
    for a, b in zip(out_c, out_e, strict=True):
        assert torch.allclose(a, b, atol=1e-5)
    for k in grad_e:
        assert torch.allclose(grad_c[k], grad_e[k], rtol=1e-4, atol=1e-5 * float(grad_e[k].abs().max())), k
