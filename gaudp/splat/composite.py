"""Front-to-back alpha compositing of sorted (pixel, Gaussian) pairs, with a hand-written backward.

Per pixel, in depth order: T_i = prod_{j<i} (1 - a_j), w_i = a_i T_i, C = sum w_i c_i, D = sum w_i z_i,
A = sum w_i = 1 - T_final; a pair is dropped once T_i (1 - a_i) <= 1e-4 (gsplat's early stop). The
per-pixel prefix products are one global float64 cumsum of log(1 - a) minus its value at the segment
start, so no per-pixel loop or padding is needed. The backward uses
dL/da_i = T_i s_i + (gA T_final - sum_{j>i} w_j s_j) / (1 - a_i) with s_j = gC . c_j + gD z_j
(one more cumsum), and per-Gaussian sums of dL/da_i a_i times the moments 1, dx, dy, dx^2, dx dy, dy^2
from which the mean, conic and opacity gradients follow without per-pair parameter gathers.
"""

from __future__ import annotations

import math

import torch

from gaudp.splat.pairs import Pairs
from gaudp.splat.project import MAX_ALPHA, T_MIN

Tensor = torch.Tensor

# Columns of the packed per-Gaussian parameter tensor (G, 10).
MX, MY, CA, CB, CC, OP, R, G, B_, Z = range(10)
NPARAM = 10
LOG_T_MIN = math.log(T_MIN)


def _transmittance(alpha: Tensor, pix: Tensor, num_pixels: int) -> tuple[Tensor, Tensor, Tensor]:
    """Exclusive transmittance T_i, early-stop mask (pixel order) and pairs per pixel (P,)."""
    la = torch.log1p(-alpha.detach()).double()
    cs = torch.cumsum(la, 0)
    counts = torch.bincount(pix, minlength=num_pixels)
    starts = (torch.cumsum(counts, 0) - counts).clamp_max(pix.numel() - 1)
    base = torch.repeat_interleave(
        (cs - la).index_select(0, starts), counts
    )  # log T before each pixel's list
    log_incl = cs - base
    keep = log_incl > LOG_T_MIN
    T = torch.exp((log_incl - la).to(alpha.dtype))
    return T, keep, counts


class _Composite(torch.autograd.Function):
    @staticmethod
    def forward(ctx, params: Tensor, pairs: Pairs) -> Tensor:
        P = pairs.num_pixels
        out = params.new_zeros(P, 5)
        ctx.pairs = pairs
        ctx.param_shape = params.shape
        if pairs.num == 0:
            return out
        alpha = pairs.alpha
        T, keep, counts = _transmittance(alpha, pairs.pix, P)
        w = torch.where(keep, alpha * T, torch.zeros_like(T))
        cz = params[:, R:].contiguous().index_select(0, pairs.gid)  # (n, 4) rgb + z
        out[:, :4].index_add_(0, pairs.pix, cz * w[:, None])
        out[:, 4].index_add_(0, pairs.pix, w)
        ctx.save_for_backward(params, T, w, cz, counts, out[:, 4].clone())
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        pairs: Pairs = ctx.pairs
        if pairs.num == 0:
            return grad.new_zeros(ctx.param_shape), None
        params, T, w, cz, counts, acc = ctx.saved_tensors
        alpha = pairs.alpha
        n = alpha.numel()
        gp = torch.repeat_interleave(grad, counts, dim=0)  # (n, 5): each pixel's gradient on its pairs
        s = torch.linalg.vecdot(gp[:, :4], cz)  # gC . c + gD z
        cs = torch.cumsum((w * s).double(), 0)
        last = (torch.cumsum(counts, 0) - 1).clamp(0, n - 1)
        suffix = (torch.repeat_interleave(cs.index_select(0, last), counts) - cs).to(
            w.dtype
        )  # sum_{j>i} w_j s_j
        t_final = torch.repeat_interleave(1 - acc, counts)
        d_alpha = T * s + (gp[:, 4] * t_final - suffix) / (1 - alpha)
        live = (w > 0) & (alpha < MAX_ALPHA)  # early-stopped pairs and the clamp pass no gradient
        buf = w.new_empty(n, 5)
        torch.mul(gp[:, :4], w[:, None], out=buf[:, 1:])
        torch.where(live, d_alpha * alpha, torch.zeros_like(T), out=buf[:, 0])
        # To candidate order: one run of pairs per Gaussian, so per-Gaussian sums are a segment reduction.
        cand = torch.empty_like(buf).index_copy_(0, pairs.perm, buf)
        da = cand[:, 0].contiguous()  # dL/dalpha * alpha
        dx, dy = pairs.cand_delta()
        lengths = pairs.run_len
        t1, t2 = da * dx, da * dy
        sums = [torch.segment_reduce(cand, "sum", lengths=lengths, axis=0)]
        sums += [
            torch.segment_reduce(x, "sum", lengths=lengths)[:, None]
            for x in (t1, t2, t1 * dx, t1 * dy, t2 * dy)
        ]
        m = params.new_zeros(params.shape[0], 10)
        m[pairs.run_gid] = torch.cat(
            sums, 1
        )  # [dA, w gC (3), w gD, dA dx, dA dy, dA dx^2, dA dx dy, dA dy^2]
        a, b, c, o = params[:, CA], params[:, CB], params[:, CC], params[:, OP]
        gparams = torch.stack(
            [
                a * m[:, 5] + b * m[:, 6],  # dL/dmx = sum dA (a dx + b dy)
                b * m[:, 5] + c * m[:, 6],
                -0.5 * m[:, 7],  # dL/da = -0.5 sum dA dx^2
                -m[:, 8],
                -0.5 * m[:, 9],
                m[:, 0] / o,
                m[:, 1],
                m[:, 2],
                m[:, 3],
                m[:, 4],
            ],
            1,
        )
        return gparams, None


def composite(params: Tensor, pairs: Pairs) -> Tensor:
    """params (G, 10) packed [mx, my, a, b, c, opacity, r, g, b, z] -> (P, 5) [C rgb, D, A] per pixel."""
    return _Composite.apply(params, pairs)


def composite_autograd(params: Tensor, pairs: Pairs) -> Tensor:
    """The same compositing through plain autograd (alpha recomputed from the gathered parameters).

    Kept for the benchmark (hand-written vs autograd backward) and as a gradient cross-check in tests.
    """
    P = pairs.num_pixels
    if pairs.num == 0:
        return params.new_zeros(P, 5) + 0 * params.sum()
    pg = params.index_select(0, pairs.gid)
    rem = pairs.pix % (pairs.width * pairs.height)
    dx = (rem % pairs.width).to(params.dtype) + 0.5 - pg[:, MX]
    dy = torch.div(rem, pairs.width, rounding_mode="floor").to(params.dtype) + 0.5 - pg[:, MY]
    sigma = 0.5 * (pg[:, CA] * dx * dx + pg[:, CC] * dy * dy) + pg[:, CB] * dx * dy
    alpha = torch.clamp(pg[:, OP] * torch.exp(-sigma), max=MAX_ALPHA)
    _, keep, counts = _transmittance(alpha, pairs.pix, P)
    la = torch.log1p(-alpha).double()
    excl = torch.cumsum(la, 0) - la
    starts = (torch.cumsum(counts, 0) - counts).clamp_max(pairs.num - 1)
    T = torch.exp((excl - torch.repeat_interleave(excl[starts], counts)).to(params.dtype))
    w = torch.where(keep, alpha * T, torch.zeros_like(T))
    vals = torch.cat([w[:, None] * pg[:, R:], w[:, None]], 1)
    return params.new_zeros(P, 5).index_add(0, pairs.pix, vals)
