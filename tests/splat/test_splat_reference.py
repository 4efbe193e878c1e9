"""torch and dense backends against a brute-force per-pixel reference written plainly here."""

from __future__ import annotations

import math

import pytest
import torch

from gaudp.splat import rasterize
from gaudp.splat.scenes import pixel_aligned_gaussians, random_gaussians, ring_cameras
from gaudp.types import Camera, Gaussians


def _rotmat(q):
    w, x, y, z = (q / q.norm()).tolist()
    return torch.tensor(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ],
        dtype=torch.float64,
    )


def brute_force(g: Gaussians, K, wfc, width, height, near=0.01, far=100.0, bg=(0.0, 0.0, 0.0)):
    """One image: every Gaussian against every pixel, float64, Python loops over Gaussians (N,) and pixels."""
    g = g.to(dtype=torch.float64)
    K = torch.as_tensor(K, dtype=torch.float64)
    cfw = torch.linalg.inv(torch.as_tensor(wfc, dtype=torch.float64))
    fx, fy, cx, cy = K[0, 0].item(), K[1, 1].item(), K[0, 2].item(), K[1, 2].item()
    splats = []
    for i in range(g.means.shape[0]):
        t = cfw[:3, :3] @ g.means[i] + cfw[:3, 3]
        x, y, z = t.tolist()
        o = g.opacities[i].item()
        if not (near < z < far):
            continue
        lim_x = (cx / fx + 0.3 * 0.5 * width / fx, (width - cx) / fx + 0.3 * 0.5 * width / fx)
        lim_y = (cy / fy + 0.3 * 0.5 * height / fy, (height - cy) / fy + 0.3 * 0.5 * height / fy)
        tx = z * min(max(x / z, -lim_x[0]), lim_x[1])
        ty = z * min(max(y / z, -lim_y[0]), lim_y[1])
        J = torch.tensor([[fx / z, 0, -fx * tx / z**2], [0, fy / z, -fy * ty / z**2]], dtype=torch.float64)
        R = _rotmat(g.quats[i])
        S = torch.diag(g.scales[i])
        cov3 = cfw[:3, :3] @ R @ S @ S @ R.T @ cfw[:3, :3].T
        cov2 = J @ cov3 @ J.T + 0.3 * torch.eye(2, dtype=torch.float64)
        det = cov2[0, 0] * cov2[1, 1] - cov2[0, 1] ** 2
        if det <= 0:
            continue
        conic = torch.linalg.inv(cov2)
        mean2 = (fx * x / z + cx, fy * y / z + cy)
        splats.append((z, mean2, conic, o, g.colors[i]))
    splats.sort(key=lambda s: s[0])
    rgb = torch.zeros(height, width, 3, dtype=torch.float64)
    depth = torch.zeros(height, width, dtype=torch.float64)
    alpha = torch.zeros(height, width, dtype=torch.float64)
    for py in range(height):
        for px in range(width):
            T, C, D = 1.0, torch.zeros(3, dtype=torch.float64), 0.0
            for z, (mx, my), conic, o, col in splats:
                d = torch.tensor([px + 0.5 - mx, py + 0.5 - my], dtype=torch.float64)
                sigma = 0.5 * float(d @ conic @ d)
                if sigma < 0 or sigma > 4.5:  # 3-sigma support
                    continue
                a = min(0.99, o * math.exp(-sigma))
                if a < 1 / 255:
                    continue
                if T * (1 - a) <= 1e-4:
                    break
                C = C + T * a * col
                D += T * a * z
                T *= 1 - a
            rgb[py, px] = C + T * torch.tensor(bg, dtype=torch.float64)
            alpha[py, px] = 1 - T
            depth[py, px] = D / max(1 - T, 1e-10)
    return rgb, depth, alpha


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("backend", ["numba", "torch", "dense"])
def test_matches_brute_force_random_scene(seed, backend):
    gen = torch.Generator().manual_seed(seed)
    W, H = 20, 14
    cams = ring_cameras(2, W, H)
    g = random_gaussians(40, gen, scale_range=(0.02, 0.25))
    bg = (0.1, 0.5, 0.9)
    out = rasterize(g, cams, W, H, background=torch.tensor(bg), backend=backend)
    assert (
        out.rgb.shape == (1, 2, H, W, 3)
        and out.depth.shape == (1, 2, H, W)
        and out.alpha.shape == (1, 2, H, W)
    )
    for v in range(2):
        rgb, depth, alpha = brute_force(g[0], cams.K[v], cams.world_from_cam[v], W, H, bg=bg)
        assert alpha.max() > 0.5  # the scene is actually visible
        assert (out.rgb[0, v].double() - rgb).abs().max() <= 1e-4
        assert (out.alpha[0, v].double() - alpha).abs().max() <= 1e-4
        hit = alpha > 1e-3  # expected depth is only meaningful where something was hit
        assert (out.depth[0, v].double() - depth)[hit].abs().max() <= 1e-4


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_matches_brute_force_with_culling_and_offscreen(backend):
    """Gaussians behind the camera, beyond far, and off-screen near the borders (Jacobian clamp)."""
    gen = torch.Generator().manual_seed(5)
    W, H = 16, 12
    cams = ring_cameras(1, W, H)
    g = random_gaussians(60, gen, extent=2.5, scale_range=(0.05, 0.4))
    out = rasterize(g, cams, W, H, near=0.5, far=3.0, backend=backend)
    rgb, depth, alpha = brute_force(g[0], cams.K[0], cams.world_from_cam[0], W, H, near=0.5, far=3.0)
    assert (out.rgb[0, 0].double() - rgb).abs().max() <= 1e-4
    assert (out.alpha[0, 0].double() - alpha).abs().max() <= 1e-4


def test_torch_matches_dense_batched_pixel_aligned():
    """Batched (B=2) pixel-aligned input, per-batch cameras: torch == dense everywhere."""
    W, H = 24, 18
    cams = ring_cameras(3, W, H)
    gen = torch.Generator().manual_seed(3)
    g1 = pixel_aligned_gaussians(cams, gen, footprint=1.0)
    g2 = pixel_aligned_gaussians(cams, gen, footprint=0.6)
    g = Gaussians.cat([g1, g2], 0)  # (2, 3, H, W)
    wfc = torch.stack([cams.world_from_cam, cams.world_from_cam.flip(0)])  # (2, 3, 4, 4)
    K = cams.K.expand(2, 3, 3, 3)
    c = Camera(K=K, world_from_cam=wfc, width=W, height=H)
    a = rasterize(g, c, W, H, backend="torch")
    b = rasterize(g, c, W, H, backend="dense")
    assert a.rgb.shape == (2, 3, H, W, 3)
    assert a.info["num_pairs"] > 0
    assert a.alpha.mean() > 0.9  # the plane fills the views
    for x, y in ((a.rgb, b.rgb), (a.depth, b.depth), (a.alpha, b.alpha)):
        assert (x - y).abs().max() <= 1e-4


def test_n_input_and_broadcast_cameras_agree():
    gen = torch.Generator().manual_seed(4)
    cams = ring_cameras(2, 12, 10)
    g = random_gaussians(30, gen)
    a = rasterize(g[0], cams, 12, 10)  # (N,) -> B = 1
    b = rasterize(
        g, Camera(K=cams.K[None], world_from_cam=cams.world_from_cam[None], width=12, height=10), 12, 10
    )
    assert a.rgb.shape == b.rgb.shape == (1, 2, 10, 12, 3)
    assert torch.equal(a.rgb, b.rgb)


def test_sort_paths_and_chunked_binning_agree(monkeypatch):
    """numpy key sort == torch.sort, and tiny candidate batches give the same pairs as one batch."""
    from gaudp.splat import pairs as pairs_mod

    keys = torch.randint(0, 2**62, (10_000,), generator=torch.Generator().manual_seed(0))
    assert torch.equal(pairs_mod.sort_keys(keys), torch.sort(keys).values)
    gen = torch.Generator().manual_seed(7)
    cams = ring_cameras(2, 20, 16)
    g = random_gaussians(50, gen, scale_range=(0.02, 0.3))
    a = rasterize(g, cams, 20, 16)
    monkeypatch.setattr(pairs_mod, "MAX_CANDIDATES", 7)
    b = rasterize(g, cams, 20, 16)
    assert a.info["num_pairs"] == b.info["num_pairs"] > 0
    assert torch.equal(a.rgb, b.rgb) and torch.equal(a.alpha, b.alpha)
