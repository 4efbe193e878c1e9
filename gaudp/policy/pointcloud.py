"""DP3 inputs: back-project depth through every agent camera into one world-frame cloud, crop, FPS.

Plain torch (pytorch3d has no wheels for current torch). FPS starts at the first valid point, so it
is deterministic; clouds with fewer valid points than requested repeat points, an empty cloud is zeros.
"""

from __future__ import annotations

import torch


def backproject(depth: torch.Tensor, K: torch.Tensor, world_from_cam: torch.Tensor) -> torch.Tensor:
    """depth (N, V, H, W) metres, K (N, V, 3, 3), world_from_cam (N, V, 4, 4) -> world xyz (N, V, H, W, 3)."""
    n, v, h, w = depth.shape
    ys, xs = torch.meshgrid(
        torch.arange(h, device=depth.device, dtype=depth.dtype) + 0.5,
        torch.arange(w, device=depth.device, dtype=depth.dtype) + 0.5,
        indexing="ij",
    )
    pix = torch.stack([xs, ys, torch.ones_like(xs)], dim=-1)  # (H, W, 3)
    rays = torch.einsum("nvij,hwj->nvhwi", torch.linalg.inv(K), pix)
    cam = rays * depth[..., None]
    R, t = world_from_cam[..., :3, :3], world_from_cam[..., :3, 3]
    return torch.einsum("nvij,nvhwj->nvhwi", R, cam) + t[:, :, None, None, :]


def farthest_point_sample(xyz: torch.Tensor, valid: torch.Tensor, k: int) -> torch.Tensor:
    """xyz (N, M, 3), valid (N, M) bool -> indices (N, k) of k mutually far valid points."""
    n, m, _ = xyz.shape
    idx = torch.zeros(n, k, dtype=torch.long, device=xyz.device)
    dist = torch.full((n, m), float("inf"), device=xyz.device, dtype=xyz.dtype)
    dist = torch.where(valid, dist, torch.full_like(dist, -1.0))
    cur = valid.to(torch.int8).argmax(dim=1)  # first valid point (0 when none)
    rows = torch.arange(n, device=xyz.device)
    for i in range(k):
        idx[:, i] = cur
        d = ((xyz - xyz[rows, cur][:, None, :]) ** 2).sum(-1)
        dist = torch.where(valid, torch.minimum(dist, d), dist)
        cur = dist.argmax(dim=1)
    return idx


def make_point_cloud(
    depth: torch.Tensor,
    K: torch.Tensor,
    world_from_cam: torch.Tensor,
    num_points: int,
    crop_min: tuple[float, float, float],
    crop_max: tuple[float, float, float],
    rgb: torch.Tensor | None = None,
    max_candidates: int | None = None,
) -> torch.Tensor:
    """All views fused, cropped, FPS'd: depth (N, V, H, W) -> (N, P, 3); with rgb (N, V, 3, H, W) (N, P, 6).

    max_candidates (default 4 P) thins the pixels by a fixed stride before FPS, which bounds its cost.
    """
    xyz = backproject(depth, K, world_from_cam).flatten(1, 3)  # (N, M, 3)
    feats = xyz
    if rgb is not None:
        feats = torch.cat([xyz, rgb.permute(0, 1, 3, 4, 2).flatten(1, 3)], dim=-1)
    lo = torch.tensor(crop_min, device=xyz.device, dtype=xyz.dtype)
    hi = torch.tensor(crop_max, device=xyz.device, dtype=xyz.dtype)
    d = depth.flatten(1)
    valid = torch.isfinite(d) & (d > 0) & ((xyz > lo) & (xyz < hi)).all(-1)
    xyz = torch.nan_to_num(xyz)
    cap = max_candidates or 4 * num_points
    stride = max(1, -(-xyz.shape[1] // cap))
    if stride > 1:
        xyz, feats, valid = xyz[:, ::stride], feats[:, ::stride], valid[:, ::stride]
    idx = farthest_point_sample(xyz, valid, num_points)
    out = torch.gather(torch.nan_to_num(feats), 1, idx[..., None].expand(-1, -1, feats.shape[-1]))
    return out * valid.any(dim=1).to(out.dtype)[:, None, None]
