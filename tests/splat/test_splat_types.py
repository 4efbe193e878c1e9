"""Gaussians helpers the rasterizer relies on: covariances, device/dtype moves, view grids, frame changes."""

from __future__ import annotations

import math

import torch

from gaudp.splat import rasterize
from gaudp.splat.scenes import pixel_aligned_gaussians, random_gaussians, ring_cameras
from gaudp.types import Camera, Gaussians, quat_to_rotmat, rotmat_to_quat


def _rand_rigid(gen: torch.Generator) -> torch.Tensor:
    q = torch.randn(4, generator=gen)
    T = torch.eye(4)
    T[:3, :3] = quat_to_rotmat(q / q.norm())
    T[:3, 3] = torch.randn(3, generator=gen)
    return T


def test_covariances_from_quats_and_scales():
    g = random_gaussians(50, torch.Generator().manual_seed(0), dtype=torch.float64)
    cov = g.covariances()
    R = quat_to_rotmat(g.quats)
    expect = R @ torch.diag_embed(g.scales**2) @ R.transpose(-1, -2)
    assert torch.allclose(cov, expect, atol=1e-12)
    assert torch.allclose(
        torch.linalg.eigvalsh(cov).sort(-1).values, (g.scales**2).sort(-1).values, atol=1e-12
    )
    # a rotation of 90 degrees about z swaps the x and y variances
    q = torch.tensor([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], dtype=torch.float64)
    g1 = Gaussians(
        means=torch.zeros(1, 3),
        quats=q[None].float(),
        scales=torch.tensor([[1.0, 2.0, 3.0]]),
        opacities=torch.ones(1),
        colors=torch.ones(1, 3),
    )
    assert torch.allclose(g1.covariances()[0].diagonal(), torch.tensor([4.0, 1.0, 9.0]), atol=1e-5)


def test_rotmat_quat_round_trip():
    q = torch.randn(200, 4, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    q = q * torch.where(q[:, :1] < 0, -1.0, 1.0)
    assert torch.allclose(rotmat_to_quat(quat_to_rotmat(q)), q, atol=1e-9)


def test_to_view_grid_flatten():
    cams = ring_cameras(3, 8, 6)
    g = pixel_aligned_gaussians(cams, torch.Generator().manual_seed(0))
    assert g.batch_shape == (1, 3, 6, 8)
    g64 = g.to(dtype=torch.float64)
    assert g64.means.dtype == torch.float64 and g64.opacities.dtype == torch.float64 and g64.frame == g.frame
    grid = g.view_grid(1)
    assert grid.batch_shape == (1, 6, 8) and torch.equal(grid.colors, g.colors[:, 1])
    flat = g.flatten(1)
    assert flat.batch_shape == (1, 3 * 6 * 8)
    assert torch.equal(flat.means[0, 48 + 8 * 2 + 3], g.means[0, 1, 2, 3])


def test_transform_moves_means_and_covariances():
    gen = torch.Generator().manual_seed(2)
    g = random_gaussians(40, gen, batch=2, dtype=torch.float64)
    T = _rand_rigid(gen).double()
    h = g.transform(T, frame="other")
    assert h.frame == "other"
    assert torch.allclose(h.means, g.means @ T[:3, :3].T + T[:3, 3], atol=1e-10)
    assert torch.allclose(h.covariances(), T[:3, :3] @ g.covariances() @ T[:3, :3].T, atol=1e-10)
    assert torch.allclose(h.quats.norm(dim=-1), torch.ones(2, 40, dtype=torch.float64))
    # per-batch transforms (B, 4, 4)
    Ts = torch.stack([T, _rand_rigid(gen).double()])
    hb = g.transform(Ts)
    assert torch.allclose(hb.means[1], g.means[1] @ Ts[1, :3, :3].T + Ts[1, :3, 3], atol=1e-10)


def test_render_is_invariant_to_a_change_of_frame():
    """Moving the Gaussians and the cameras by the same rigid transform renders the same images."""
    gen = torch.Generator().manual_seed(3)
    W, H = 24, 18
    cams = ring_cameras(2, W, H)
    g = random_gaussians(80, gen)
    T = _rand_rigid(gen)
    a = rasterize(g, cams, W, H)
    moved = Camera(K=cams.K, world_from_cam=T @ cams.world_from_cam, width=W, height=H)
    b = rasterize(g.transform(T), moved, W, H)
    assert a.alpha.max() > 0.5
    assert (a.rgb - b.rgb).abs().max() < 1e-3 and (a.depth - b.depth).abs().max() < 1e-3
