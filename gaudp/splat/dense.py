"""Dense reference compositor: every Gaussian against every pixel, plain autograd.

The test oracle's twin inside the library and the benchmark baseline. Memory is bounded by evaluating
pixel chunks under activation checkpointing, so it runs (slowly) at benchmark sizes too.
"""

from __future__ import annotations

import torch
from torch.utils.checkpoint import checkpoint

from gaudp.splat.project import ALPHA_MIN, MAX_ALPHA, SIGMA_CUT, T_MIN, Projected

Tensor = torch.Tensor


def _chunk(px: Tensor, py: Tensor, m2d: Tensor, con: Tensor, op: Tensor, cz: Tensor) -> Tensor:
    """Pixels (p,) against depth-sorted Gaussians (G, ...) -> (p, 5) [C rgb, D, A]."""
    dx = px[:, None] - m2d[None, :, 0]
    dy = py[:, None] - m2d[None, :, 1]
    sigma = 0.5 * (con[:, 0] * dx * dx + con[:, 2] * dy * dy) + con[:, 1] * dx * dy
    raw = op * torch.exp(-sigma)
    ok = (sigma >= 0) & (sigma <= SIGMA_CUT) & (raw >= ALPHA_MIN)
    alpha = torch.where(ok, torch.clamp(raw, max=MAX_ALPHA), torch.zeros_like(raw))
    t_incl = torch.cumprod(1 - alpha, dim=1)
    t_excl = torch.cat([torch.ones_like(t_incl[:, :1]), t_incl[:, :-1]], 1)
    w = alpha * t_excl * (t_incl > T_MIN).detach()
    return torch.cat([w @ cz, w.sum(1, keepdim=True)], 1)


def composite_dense(proj: Projected, width: int, height: int, max_elems: int = 1 << 23) -> Tensor:
    """Projected (I, N) -> (I * H * W, 5) [C rgb, D, A]; pixel chunks of at most `max_elems` evaluations."""
    n_img, N = proj.depths.shape
    dev, dt = proj.means2d.device, proj.means2d.dtype
    ys, xs = torch.meshgrid(torch.arange(height, device=dev), torch.arange(width, device=dev), indexing="ij")
    px = xs.reshape(-1).to(dt) + 0.5
    py = ys.reshape(-1).to(dt) + 0.5
    outs = []
    for i in range(n_img):
        valid = proj.valid[i]
        key = torch.where(valid, proj.depths[i].detach(), torch.full_like(proj.depths[i], float("inf")))
        order = torch.argsort(key, stable=True)[: int(valid.sum())]
        m2d, con = proj.means2d[i][order], proj.conics[i][order]
        op = proj.opacities[i][order]
        cz = torch.cat([proj.colors[i][order], proj.depths[i][order, None]], 1)
        step = max(1, max_elems // max(1, order.numel()))
        for s in range(0, px.numel(), step):
            args = (px[s : s + step], py[s : s + step], m2d, con, op, cz)
            if torch.is_grad_enabled() and any(t.requires_grad for t in args):
                outs.append(checkpoint(_chunk, *args, use_reentrant=False))
            else:
                outs.append(_chunk(*args))
    return torch.cat(outs, 0)
