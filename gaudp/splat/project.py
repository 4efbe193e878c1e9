"""EWA projection of 3D Gaussians into pinhole images (the 3DGS / gsplat math, differentiable by autograd).

Projection touches each (Gaussian, view) once, so plain autograd is cheap here; only the per-pixel
compositing needs a hand-written backward (see composite.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gaudp.types import quat_to_rotmat

Tensor = torch.Tensor

EPS2D = 0.3  # low-pass dilation added to the 2D covariance (pixels^2), as 3DGS / gsplat
MAX_ALPHA = 0.99  # alpha clamp (gsplat >= 1.6, Inria rasterizer)
ALPHA_MIN = 1.0 / 255.0  # contributions below this alpha are skipped
T_MIN = 1e-4  # stop compositing a pixel once its transmittance would fall to this
SIGMA_CUT = 4.5  # 3-sigma support: a pixel is touched only where 0.5 * d^T Sigma2d^-1 d <= 4.5


@dataclass
class Projected:
    """Per (image, Gaussian) screen-space parameters; I = B * V images. Culled entries have valid False.

    means2d (I, N, 2) pixels; conics (I, N, 3) = (a, b, c) of the inverse 2D covariance; depths (I, N)
    camera z; opacities (I, N); colors (I, N, 3); boxes (I, N, 4) int64 inclusive pixel box
    (x0, y0, x1, y1) clipped to the image, which holds every pixel the Gaussian can touch.
    """

    means2d: Tensor
    conics: Tensor
    depths: Tensor
    opacities: Tensor
    colors: Tensor
    boxes: Tensor
    valid: Tensor


def project(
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
    eps2d: float = EPS2D,
) -> Projected:
    """Project (B, N) Gaussians into (B, V) cameras (K (B, V, 3, 3), cam_from_world (B, V, 4, 4)).

    Off-screen centres clamp the Jacobian's tx/tz to 1.3 x the field of view (gsplat's `_persp_proj`) so
    that Gaussians far outside the image do not get huge footprints; the 2D mean stays unclamped.
    """
    return Projected(
        *_project(means, quats, scales, opacities, colors, K, cam_from_world, width, height, near, far, eps2d)
    )


def _project(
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
    eps2d: float,
) -> tuple[Tensor, ...]:
    """The Projected fields as a tuple."""
    B, N = means.shape[:2]
    V = K.shape[1]
    R = quat_to_rotmat(quats)  # (B, N, 3, 3)
    M = R * scales[..., None, :]  # Sigma = M M^T
    Rcw, tcw = cam_from_world[..., :3, :3], cam_from_world[..., :3, 3]
    pc = torch.einsum("bvij,bnj->bvni", Rcw, means) + tcw[:, :, None, :]  # (B, V, N, 3)
    x, y, z = pc.unbind(-1)
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]  # (B, V, 1)
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    zvalid = (z > near) & (z < far)
    zs = torch.where(zvalid, z, torch.ones_like(z))  # keeps culled entries finite (no NaN gradients)
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    u = torch.minimum(torch.maximum(x / zs, -(cx / fx + 0.3 * tan_x)), (width - cx) / fx + 0.3 * tan_x)
    v = torch.minimum(torch.maximum(y / zs, -(cy / fy + 0.3 * tan_y)), (height - cy) / fy + 0.3 * tan_y)
    # Rows of J W (J the 2x3 perspective Jacobian, W = R_cw), then T = J W R_g diag(s): Sigma_2d = T T^T.
    # Written elementwise: batched 2x3 @ 3x3 matmuls are slow on CPU for 1e5 tiny matrices.
    r0, r1, r2 = (Rcw[:, :, None, i, :] for i in range(3))  # (B, V, 1, 3)
    jw0 = (fx / zs)[..., None] * (r0 - u[..., None] * r2)  # (B, V, N, 3)
    jw1 = (fy / zs)[..., None] * (r1 - v[..., None] * r2)
    m0, m1, m2 = (M[:, None, :, i, :] for i in range(3))  # rows of R_g diag(s): (B, 1, N, 3)
    t0 = jw0[..., 0:1] * m0 + jw0[..., 1:2] * m1 + jw0[..., 2:3] * m2
    t1 = jw1[..., 0:1] * m0 + jw1[..., 1:2] * m1 + jw1[..., 2:3] * m2
    c00 = (t0 * t0).sum(-1) + eps2d
    c01 = (t0 * t1).sum(-1)
    c11 = (t1 * t1).sum(-1) + eps2d
    det = c00 * c11 - c01 * c01
    dvalid = det > 0
    dets = torch.where(dvalid, det, torch.ones_like(det))
    conics = torch.stack([c11 / dets, -c01 / dets, c00 / dets], -1)
    means2d = torch.stack([fx * x / zs + cx, fy * y / zs + cy], -1)
    op = opacities[:, None].expand(B, V, N)
    valid = zvalid & dvalid & (op >= ALPHA_MIN)
    with torch.no_grad():
        # Largest Mahalanobis^2 with alpha >= 1/255 inside the 3-sigma cut, per axis extent sqrt(m2 * var).
        m2 = 2.0 * torch.clamp(torch.log(op.clamp_min(1e-30) * 255.0), 0.0, SIGMA_CUT)
        rx = torch.sqrt(m2 * c00.clamp_min(0)) + 1e-4
        ry = torch.sqrt(m2 * c11.clamp_min(0)) + 1e-4
        mx, my = means2d[..., 0], means2d[..., 1]
        big = float(4 * max(width, height) + 16)
        x0 = torch.ceil((mx - rx - 0.5).clamp(-big, big)).clamp_min(0)
        x1 = torch.floor((mx + rx - 0.5).clamp(-big, big)).clamp_max(width - 1)
        y0 = torch.ceil((my - ry - 0.5).clamp(-big, big)).clamp_min(0)
        y1 = torch.floor((my + ry - 0.5).clamp(-big, big)).clamp_max(height - 1)
        valid = valid & (x0 <= x1) & (y0 <= y1) & torch.isfinite(rx) & torch.isfinite(ry)
        boxes = torch.stack([x0, y0, x1, y1], -1).long()
    n_img = B * V
    return (
        means2d.reshape(n_img, N, 2),
        conics.reshape(n_img, N, 3),
        z.reshape(n_img, N),
        op.reshape(n_img, N),
        colors[:, None].expand(B, V, N, 3).reshape(n_img, N, 3),
        boxes.reshape(n_img, N, 4),
        valid.reshape(n_img, N),
    )
