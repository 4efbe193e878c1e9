"""Analytic cases: a head-on isotropic Gaussian, occlusion, and the depth of a plane of small Gaussians."""

from __future__ import annotations

import math

import pytest
import torch

from gaudp.splat import project, rasterize
from gaudp.types import Camera, Gaussians

W, H, F = 40, 30, 30.0
K = torch.tensor([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
EYE = torch.eye(4)
CAM = Camera(K=K[None], world_from_cam=EYE[None], width=W, height=H)


def _g(means, scales, opac, colors) -> Gaussians:
    n = len(means)
    q = torch.zeros(n, 4)
    q[:, 0] = 1
    s = torch.as_tensor(scales, dtype=torch.float32)
    return Gaussians(
        means=torch.tensor(means),
        quats=q,
        scales=s[:, None].expand(n, 3).clone(),
        opacities=torch.tensor(opac),
        colors=torch.tensor(colors),
    )


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_isotropic_head_on_centre_and_spread(backend):
    X, Y, Z, s, o = 0.05, -0.1, 2.0, 0.1, 0.6
    g = _g([[X, Y, Z]], [s], [o], [[1.0, 1.0, 1.0]])
    u, v = F * X / Z + W / 2, F * Y / Z + H / 2
    var = (F * s / Z) ** 2 + 0.3  # EWA: (f s / z)^2 plus the 0.3 px dilation (exact up to the tiny x/z term)
    p = project(
        g.means[None],
        g.quats[None],
        g.scales[None],
        g.opacities[None],
        g.colors[None],
        K[None, None],
        EYE[None, None],
        W,
        H,
        0.01,
        100.0,
    )
    assert torch.allclose(p.means2d[0, 0], torch.tensor([u, v]), atol=1e-5)
    # Off-axis Jacobian term: J has -f x / z^2 in the third column, adding (f s x / z^2)^2 to var_xx.
    var_x = var + (F * s * X / Z**2) ** 2
    var_y = var + (F * s * Y / Z**2) ** 2
    cov = torch.linalg.inv(
        torch.tensor([[p.conics[0, 0, 0], p.conics[0, 0, 1]], [p.conics[0, 0, 1], p.conics[0, 0, 2]]])
    )
    assert abs(cov[0, 0].item() - var_x) < 1e-4 and abs(cov[1, 1].item() - var_y) < 1e-4
    # Rendered alpha is o * exp(-|d|^2 / (2 var)): fit the log-quadratic and recover centre and spread.
    out = rasterize(g, CAM, W, H, backend=backend)
    a = out.alpha[0, 0].double()
    ys, xs = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(W) + 0.5, indexing="ij")
    m = a > 0.02
    la = torch.log(a[m])
    x, y = xs[m].double(), ys[m].double()
    A = torch.stack([torch.ones_like(x), x, y, x * x, y * y, x * y], 1)
    c = torch.linalg.lstsq(A, la[:, None]).solution[:, 0]
    Q = torch.tensor([[-2 * c[3], -c[5]], [-c[5], -2 * c[4]]], dtype=torch.float64)  # fitted conic
    cov_fit = torch.linalg.inv(Q)
    centre = cov_fit @ c[1:3]
    cov_xy = (F * s) ** 2 * X * Y / Z**4
    expect = torch.tensor([[var_x, cov_xy], [cov_xy, var_y]], dtype=torch.float64)
    assert (cov_fit - expect).abs().max() < 1e-3
    assert (centre - torch.tensor([u, v], dtype=torch.float64)).abs().max() < 1e-3
    peak = math.exp(c[0].item() + 0.5 * float(centre @ Q @ centre))
    assert abs(peak - o) < 1e-3
    assert out.alpha[0, 0].max() <= o + 1e-6
    assert torch.allclose(out.depth[0, 0][m], torch.full_like(out.depth[0, 0][m], Z), atol=1e-5)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_opaque_near_gaussian_hides_far_one(backend):
    near = [0.0, 0.0, 1.0]
    far = [0.0, 0.0, 3.0]
    g = _g([far, near], [0.5, 0.3], [0.5, 1.0], [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # far blue listed first
    out = rasterize(g, CAM, W, H, background=torch.tensor([0.0, 1.0, 0.0]), backend=backend)
    c = out.rgb[0, 0, H // 2, W // 2]
    # Near red at alpha 0.99 (the clamp); the far blue (alpha ~0.5) and the green background share T = 0.01.
    assert abs(c[0].item() - 0.99) < 1e-5
    assert 0.0045 < c[2].item() < 0.00501 and 0.0045 < c[1].item() < 0.0051
    assert abs(out.depth[0, 0, H // 2, W // 2].item() - 1.0) < 0.03
    # Two opaque near layers: T would fall to 1e-4 at the second, so compositing stops: nothing behind.
    g2 = _g(
        [far, near, [0.0, 0.0, 1.1]],
        [0.5, 0.3, 0.3],
        [1.0, 1.0, 1.0],
        [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
    )
    c2 = rasterize(g2, CAM, W, H, backend=backend).rgb[0, 0, H // 2, W // 2]
    assert abs(c2[0].item() - 0.99) < 1e-5 and c2[2].item() == 0.0
    # Swap depths: now blue is in front and wins.
    g3 = _g([[0.0, 0.0, 0.5], near], [0.3, 0.3], [1.0, 1.0], [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    c3 = rasterize(g3, CAM, W, H, backend=backend).rgb[0, 0, H // 2, W // 2]
    assert c3[2] > 0.985 and c3[0] < 0.0101


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_plane_of_small_gaussians_renders_plane_depth(backend):
    """One small Gaussian per pixel on the tilted plane z = 2 + 0.3 x: expected depth = the plane's depth."""
    ys, xs = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(W) + 0.5, indexing="ij")
    dx, dy = (xs - W / 2) / F, (ys - H / 2) / F  # ray directions with z = 1
    t = 2.0 / (1 - 0.3 * dx)  # z along each pixel ray on the plane
    means = torch.stack([t * dx, t * dy, t], -1).reshape(-1, 3)
    n = means.shape[0]
    q = torch.zeros(n, 4)
    q[:, 0] = 1
    g = Gaussians(
        means=means,
        quats=q,
        scales=(0.7 * t / F).reshape(-1, 1).expand(n, 3).clone(),
        opacities=torch.full((n,), 0.8),
        colors=torch.rand(n, 3, generator=torch.Generator().manual_seed(0)),
    )
    out = rasterize(g, CAM, W, H, backend=backend)
    inner = (slice(3, H - 3), slice(3, W - 3))
    assert out.alpha[0, 0][inner].min() > 0.95
    err = (out.depth[0, 0] - t)[inner]
    # Front-to-back compositing favours the nearer neighbours, so the bias is towards the camera and below
    # the depth step between adjacent pixels (dt/du = 0.6 / (F (1 - 0.3 dx)^2)).
    step = (0.6 / (F * (1 - 0.3 * dx) ** 2))[inner]
    assert (err.abs() <= step).all()
    assert (err.abs() / t[inner]).max() < 0.015 and err.mean() < 0
    # Head-on plane z = 2: every Gaussian has the same depth, so the expected depth is exactly 2.
    g_flat = Gaussians(
        means=torch.stack([2 * dx, 2 * dy, torch.full_like(dx, 2.0)], -1).reshape(-1, 3),
        quats=q,
        scales=torch.full((n, 3), 0.7 * 2 / F),
        opacities=torch.full((n,), 0.8),
        colors=g.colors,
    )
    d = rasterize(g_flat, CAM, W, H, backend=backend).depth[0, 0]
    assert (d[inner] - 2.0).abs().max() < 1e-5
