"""Synthetic Gaussian scenes for tests and benchmarks: random clouds, pixel-aligned "reconstructor" fields."""

from __future__ import annotations

import math

import torch

from gaudp.types import Camera, Gaussians, intrinsics_from_fov

Tensor = torch.Tensor


def look_at(eye: Tensor, target: Tensor, up: Tensor | None = None) -> Tensor:
    """world_from_cam (4, 4), OpenCV axes (z towards target, y down)."""
    up = torch.tensor([0.0, 0.0, 1.0], dtype=eye.dtype) if up is None else up
    z = target - eye
    z = z / z.norm()
    x = torch.linalg.cross(z, up)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    T = torch.eye(4, dtype=eye.dtype)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def ring_cameras(
    num_views: int,
    width: int,
    height: int,
    radius: float = 2.0,
    fovy: float = 0.9,
    dtype: torch.dtype = torch.float32,
) -> Camera:
    """`num_views` cameras on an arc aimed at the origin: K (V, 3, 3), world_from_cam (V, 4, 4)."""
    K = torch.as_tensor(intrinsics_from_fov(fovy, width, height), dtype=dtype)
    poses = []
    for v in range(num_views):
        ang = -0.6 + 1.2 * v / max(1, num_views - 1) if num_views > 1 else 0.0
        eye = torch.tensor([radius * math.cos(ang), radius * math.sin(ang), 1.0], dtype=dtype)
        poses.append(look_at(eye, torch.zeros(3, dtype=dtype)))
    return Camera(
        K=K.expand(num_views, 3, 3).clone(), world_from_cam=torch.stack(poses), width=width, height=height
    )


def random_gaussians(
    num: int,
    generator: torch.Generator,
    batch: int = 1,
    extent: float = 0.6,
    scale_range: tuple[float, float] = (0.01, 0.08),
    dtype: torch.dtype = torch.float32,
) -> Gaussians:
    """A random cloud (batch, num) in a cube of half-size `extent` around the origin."""

    def rnd(*shape):
        return torch.rand(*shape, generator=generator, dtype=dtype)

    q = torch.randn(batch, num, 4, generator=generator, dtype=dtype)
    lo, hi = scale_range
    return Gaussians(
        means=(rnd(batch, num, 3) * 2 - 1) * extent,
        quats=q / q.norm(dim=-1, keepdim=True),
        scales=lo * (hi / lo) ** rnd(batch, num, 3),
        opacities=0.05 + 0.9 * rnd(batch, num),
        colors=rnd(batch, num, 3),
    )


def pixel_aligned_gaussians(
    cameras: Camera, generator: torch.Generator, footprint: float = 0.5, dtype: torch.dtype = torch.float32
) -> Gaussians:
    """One Gaussian per pixel of every view (1, V, H, W), as a feed-forward reconstructor predicts them.

    Centres lie on the ground plane z = 0 plus a bump of radius 0.4 at the origin, seen along each pixel's
    ray; std-devs are `footprint` pixels at their depth (s = footprint * z / f), random rotations/colours.
    """
    K = torch.as_tensor(cameras.K, dtype=dtype)
    wfc = torch.as_tensor(cameras.world_from_cam, dtype=dtype)
    V, W, H = K.shape[0], cameras.width, cameras.height
    ys, xs = torch.meshgrid(
        torch.arange(H, dtype=dtype) + 0.5, torch.arange(W, dtype=dtype) + 0.5, indexing="ij"
    )
    pix = torch.stack([xs, ys, torch.ones_like(xs)], -1)  # (H, W, 3)
    rays_c = torch.einsum("vij,hwj->vhwi", torch.linalg.inv(K), pix)
    rays_w = torch.einsum("vij,vhwj->vhwi", wfc[:, :3, :3], rays_c)
    origin = wfc[:, None, None, :3, 3]
    t_plane = -origin[..., 2] / rays_w[..., 2].clamp(max=-1e-6)  # rays point down towards z = 0
    # sphere of radius 0.4 at the origin: |o + t d|^2 = r^2
    d_dot = (origin * rays_w).sum(-1)
    dd = (rays_w * rays_w).sum(-1)
    disc = d_dot**2 - dd * ((origin**2).sum(-1) - 0.16)
    t_sph = (-d_dot - disc.clamp_min(0).sqrt()) / dd
    t = torch.where(disc > 0, torch.minimum(t_sph, t_plane), t_plane)
    means = origin + t[..., None] * rays_w
    z = t * rays_c[..., 2]
    f = K[:, 0, 0].reshape(V, 1, 1)
    s = footprint * z / f
    q = torch.randn(V, H, W, 4, generator=generator, dtype=dtype)
    r = torch.rand(V, H, W, 3, generator=generator, dtype=dtype)
    return Gaussians(
        means=means[None],
        quats=(q / q.norm(dim=-1, keepdim=True))[None],
        scales=(s[..., None] * (0.7 + 0.6 * r))[None],
        opacities=(0.3 + 0.65 * torch.rand(V, H, W, generator=generator, dtype=dtype))[None],
        colors=torch.rand(V, H, W, 3, generator=generator, dtype=dtype)[None],
        frame="world",
    )
