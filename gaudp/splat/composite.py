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

from gaudp.splat.fuse import kernel
from gaudp.splat.pairs import Pairs, flat_nonzero
from gaudp.splat.project import MAX_ALPHA, T_MIN

Tensor = torch.Tensor

# Columns of the packed per-Gaussian parameter tensor (G, 10).
MX, MY, CA, CB, CC, OP, R, G, B_, Z = range(10)
LOG_T_MIN = math.log(T_MIN)


@kernel
def _k_log1m(alpha: Tensor) -> tuple[Tensor, Tensor]:
    la = torch.log1p(-alpha)
    return la, la.double()


@kernel
def _k_log_t(cs: Tensor, la: Tensor, base: Tensor, pix: Tensor) -> tuple[Tensor, Tensor]:
    """Exclusive log T and the early-stop mask from the global float64 cumsum and each pixel's base."""
    log_incl = (cs - base.index_select(0, pix)).to(la.dtype)
    return log_incl - la, log_incl > LOG_T_MIN


@kernel
def _k_weights(alpha: Tensor, log_t: Tensor, gid: Tensor, r: Tensor, g: Tensor, b: Tensor, z: Tensor):
    T = torch.exp(log_t)
    w = alpha * T
    return (
        T,
        w,
        w * r.index_select(0, gid),
        w * g.index_select(0, gid),
        w * b.index_select(0, gid),
        w * z.index_select(0, gid),
    )


@kernel
def _k_bwd_s(pix, gid, w, g0, g1, g2, g3, r, g, b, z):
    """s = gC . c + gD z per pair, w s in float64 (for the suffix cumsum), and w gC, w gD per pair."""
    q0, q1, q2, q3 = (x.index_select(0, pix) for x in (g0, g1, g2, g3))
    s = q0 * r.index_select(0, gid) + q1 * g.index_select(0, gid) + q2 * b.index_select(0, gid)
    s = s + q3 * z.index_select(0, gid)
    return s, (w * s).double(), w * q0, w * q1, w * q2, w * q3


@kernel
def _k_bwd_da(s, cs, tot, tf, pix, T, alpha):
    """dL/dalpha * alpha = (T s + (gA T_final - sum_{j>i} w_j s_j) / (1 - a)) a; none through the clamp."""
    suffix = (tot.index_select(0, pix) - cs).to(alpha.dtype)
    d_alpha = T * s + (tf.index_select(0, pix) - suffix) / (1 - alpha)
    return torch.where(alpha < MAX_ALPHA, d_alpha * alpha, torch.zeros_like(alpha))


@kernel
def _k_moments(da, dx, dy):
    t1, t2 = da * dx, da * dy
    return t1, t2, t1 * dx, t1 * dy, t2 * dy


def _log_transmittance(alpha: Tensor, pix: Tensor, counts: Tensor) -> tuple[Tensor, Tensor]:
    """Per pair (pixel order): exclusive log T_i and the early-stop keep mask.

    The global cumsum runs in float64 (2.7M terms); only the per-pixel difference is cast back.
    """
    la, la64 = _k_log1m(alpha.detach())
    cs = torch.cumsum(la64, 0)
    starts = (torch.cumsum(counts, 0) - counts).clamp_max(pix.numel() - 1)
    base = cs.index_select(0, starts) - la64.index_select(0, starts)  # (P,) log T before each list
    return _k_log_t(cs, la, base, pix)


def _transmittance(alpha: Tensor, pix: Tensor, num_pixels: int) -> tuple[Tensor, Tensor, Tensor]:
    """Exclusive transmittance T_i, early-stop mask (pixel order) and pairs per pixel (P,)."""
    counts = torch.bincount(pix, minlength=num_pixels)
    log_t, keep = _log_transmittance(alpha, pix, counts)
    return torch.exp(log_t), keep, counts


def _seg_sum(x: Tensor, lengths: Tensor) -> Tensor:
    return torch.segment_reduce(x, "sum", lengths=lengths)


class _Composite(torch.autograd.Function):
    """All per-pair work is on 1-D tensors: (n, k) row layouts run 5-10x slower on CPU (row loops).

    Elementwise chains are `fuse.kernel`s (eager, or one compiled loop each); scans, segment sums and
    scatters stay eager between them.
    """

    @staticmethod
    def forward(ctx, params: Tensor, pairs: Pairs) -> Tensor:
        P = pairs.num_pixels
        ctx.pairs = pairs
        ctx.param_shape = params.shape
        if pairs.num == 0:
            ctx.empty = True
            return params.new_zeros(P, 5)
        ctx.empty = False
        alpha, pix, gid, perm = pairs.alpha, pairs.pix, pairs.gid, pairs.perm
        counts = torch.bincount(pix, minlength=P)
        log_t, keep = _log_transmittance(alpha, pix, counts)
        # Early stop: pairs behind T <= 1e-4 do nothing in forward or backward; drop them once here.
        idx = flat_nonzero(keep)
        if idx.numel() < alpha.numel():
            alpha, pix, gid, perm, log_t = (x.index_select(0, idx) for x in (alpha, pix, gid, perm, log_t))
            counts = torch.bincount(pix, minlength=P)
        cols = params.detach()[:, R:].t().contiguous()  # (4, G) rgb, z
        T, w, *wv = _k_weights(alpha, log_t, gid, *cols)
        out = torch.stack([_seg_sum(x, counts) for x in wv] + [_seg_sum(w, counts)], 1)
        ctx.save_for_backward(params, cols, alpha, T, w, pix, gid, perm, counts, out[:, 4].clone())
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        if ctx.empty:
            return grad.new_zeros(ctx.param_shape), None
        pairs: Pairs = ctx.pairs
        params, cols, alpha, T, w, pix, gid, perm, counts, acc = ctx.saved_tensors
        n = alpha.numel()
        gt = grad.t().contiguous()  # (5, P)
        s, ws, *wg = _k_bwd_s(pix, gid, w, gt[0], gt[1], gt[2], gt[3], *cols)
        cs = torch.cumsum(ws, 0)
        ends = (torch.cumsum(counts, 0) - 1).clamp(0, n - 1)
        da = _k_bwd_da(s, cs, cs.index_select(0, ends), gt[4] * (1 - acc), pix, T, alpha)
        ng = params.shape[0]
        # Colour / depth gradients: per-Gaussian sums of w gC, scattered by Gaussian in pixel order.
        gcol = [params.new_zeros(ng).index_add_(0, gid, x) for x in wg]
        # Geometry: in candidate order (one run per Gaussian) the moments of dA are segment sums.
        da_c = alpha.new_zeros(pairs.num).index_copy_(0, perm, da)
        lengths = pairs.run_len
        sums = [_seg_sum(x, lengths) for x in (da_c, *_k_moments(da_c, pairs.cand_dx, pairs.cand_dy))]
        m = params.new_zeros(ng, 6).index_copy_(0, pairs.run_gid, torch.stack(sums, 1))
        a, b, c, o = params[:, CA], params[:, CB], params[:, CC], params[:, OP]
        gparams = torch.stack(
            [
                a * m[:, 1] + b * m[:, 2],  # dL/dmx = sum dA (a dx + b dy)
                b * m[:, 1] + c * m[:, 2],
                -0.5 * m[:, 3],  # dL/da = -0.5 sum dA dx^2
                -m[:, 4],
                -0.5 * m[:, 5],
                m[:, 0] / o,
                *gcol,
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
