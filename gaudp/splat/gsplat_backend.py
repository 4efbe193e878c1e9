"""Adapter to gsplat's CUDA rasterizer (optional extra `gaudp-workbench[cuda]`).

gsplat wants cam_from_world view matrices and wxyz quaternions (ours already are), returns
"RGB+ED" as colour channels plus expected depth normalised by alpha (clamped at 1e-10), matching ours.
The background is composited here rather than by gsplat so that the depth channel never sees it.
Known differences: gsplat composites every Gaussian of a tile (beyond our 3-sigma cut where alpha >= 1/255),
uses a 3.33-sigma tile radius, and versions <= 1.5.3 clamp alpha at 0.999 instead of 0.99.
"""

from __future__ import annotations

import torch

Tensor = torch.Tensor


def available() -> bool:
    try:
        import gsplat  # noqa: F401
    except Exception:
        return False
    return True


def rasterize_gsplat(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    K: Tensor,
    cam_from_world: Tensor,
    width: int,
    height: int,
    near: float,
    far: float,
) -> tuple[Tensor, Tensor, Tensor]:
    """(B, N) Gaussians, (B, V) cameras -> C (B, V, H, W, 3) without background, ED and A (B, V, H, W)."""
    import gsplat

    rgbs, depths, alphas = [], [], []
    for b in range(means.shape[0]):  # gsplat < 1.5 has no batch dims; B is small
        out, alpha, _meta = gsplat.rasterization(
            means=means[b],
            quats=quats[b],
            scales=scales[b],
            opacities=opacities[b],
            colors=colors[b],
            viewmats=cam_from_world[b],
            Ks=K[b],
            width=width,
            height=height,
            near_plane=near,
            far_plane=far,
            eps2d=0.3,
            sh_degree=None,
            packed=False,
            render_mode="RGB+ED",
            rasterize_mode="classic",
        )
        rgbs.append(out[..., :3])
        depths.append(out[..., 3])
        alphas.append(alpha[..., 0])
    return torch.stack(rgbs), torch.stack(depths), torch.stack(alphas)
