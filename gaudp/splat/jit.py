"""The "numba" CPU backend: front-to-back compositing as one compiled loop over Gaussians, no pair lists.

Why a loop and not pairs: Gaussians arrive sorted by (image, depth), so visiting each one's pixel box in
that order and updating a per-pixel transmittance *is* per-pixel front-to-back compositing; nothing has
to be binned, sorted or gathered. Eager PyTorch pays ~260 ns per (pixel, Gaussian) pair in tensor
traffic (the torch backend, as profiled); a compiled loop pays a few ns. The backward walks the
same list back to front, recovering each T_i from T_final by division (alpha <= 0.99 keeps that exact
enough in float64) and keeping a per-pixel suffix sum, as gsplat's backward does per tile.

The math is the torch backend's (composite.py): the support test 0 <= sigma <= min(4.5, ln(255 o)),
alpha = min(o exp(-sigma), 0.99), early stop once T_i (1 - a_i) <= 1e-4; the same packed (G, 10)
parameters in, the same (P, 5) [C rgb, D, A] per pixel out. Arithmetic is float64 inside whatever the
input dtype. Single-threaded and `nogil`, so it is safe to call from several threads at once.
Compiled on first use (a few seconds; cached on disk next to this file when writable).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from gaudp.splat.project import ALPHA_MIN, MAX_ALPHA, SIGMA_CUT, T_MIN

Tensor = torch.Tensor
# The early stop T_i (1 - a_i) <= T_MIN with float32's rounding: the float32 backends (torch, gsplat) stop at
# exactly-on-the-boundary cases (two 0.99 layers: 0.01 * 0.01) that float64 would let through by 1e-20.
T_STOP = T_MIN * (1 + 1e-6)

try:  # numba is a regular dependency; a broken install must not take the other backends with it
    import numba

    _IMPORT_ERROR: str | None = None
except Exception as e:  # pragma: no cover - exercised only without numba
    numba = None
    _IMPORT_ERROR = f"{type(e).__name__}: {e}"


def available() -> bool:
    return numba is not None


def unavailable_reason() -> str | None:
    return _IMPORT_ERROR


def _forward_kernel(prm, boxes, image, width, height, out, trans, last):  # pragma: no cover - compiled
    """prm (G, 10) float64 in (image, depth) order; out (P, 5) zeros; trans (P,) ones; last (P,) -1.
    Returns the number of pairs that pass the support test (as the torch backend's pair count)."""
    hw = width * height
    n_pairs = 0
    for g in range(prm.shape[0]):
        mx, my = prm[g, 0], prm[g, 1]
        ca, cb, cc, op = prm[g, 2], prm[g, 3], prm[g, 4], prm[g, 5]
        thr = min(math.log(op / ALPHA_MIN), SIGMA_CUT)
        base = image[g] * hw
        for y in range(boxes[g, 1], boxes[g, 3] + 1):
            dy = y + 0.5 - my
            row = base + y * width
            for x in range(boxes[g, 0], boxes[g, 2] + 1):
                dx = x + 0.5 - mx
                sigma = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                if sigma < 0.0 or sigma > thr:
                    continue
                n_pairs += 1
                p = row + x
                t = trans[p]
                if t <= 0.0:  # this pixel already stopped
                    continue
                alpha = min(op * math.exp(-sigma), MAX_ALPHA)
                t_next = t * (1.0 - alpha)
                if t_next <= T_STOP:
                    trans[p] = -t  # stopped; -T keeps T_final for the backward
                    continue
                w = alpha * t
                out[p, 0] += w * prm[g, 6]
                out[p, 1] += w * prm[g, 7]
                out[p, 2] += w * prm[g, 8]
                out[p, 3] += w * prm[g, 9]
                out[p, 4] += w
                trans[p] = t_next
                last[p] = g
    return n_pairs


def _backward_kernel(
    prm, boxes, image, width, height, grad, trans, last, gprm
):  # pragma: no cover - compiled
    """grad (P, 5) dL/d[C rgb, D, A]; trans (P,) the forward's final T (negated where stopped) and last (P,)
    the last contributing Gaussian per pixel. Writes dL/dprm into gprm (G, 10) zeros."""
    hw = width * height
    n_pix = trans.shape[0]
    t_cur = np.abs(trans)  # T after the current Gaussian, walking back to front
    t_fin = t_cur.copy()
    suffix = np.zeros(n_pix)  # sum over later pairs of w_j s_j
    for g in range(prm.shape[0] - 1, -1, -1):
        mx, my = prm[g, 0], prm[g, 1]
        ca, cb, cc, op = prm[g, 2], prm[g, 3], prm[g, 4], prm[g, 5]
        r, gg, b, z = prm[g, 6], prm[g, 7], prm[g, 8], prm[g, 9]
        thr = min(math.log(op / ALPHA_MIN), SIGMA_CUT)
        base = image[g] * hw
        d_mx = d_my = d_a = d_b = d_c = d_op = d_r = d_g = d_bl = d_z = 0.0
        for y in range(boxes[g, 1], boxes[g, 3] + 1):
            dy = y + 0.5 - my
            row = base + y * width
            for x in range(boxes[g, 0], boxes[g, 2] + 1):
                p = row + x
                if g > last[p]:  # behind the early stop, or the pixel never hit
                    continue
                dx = x + 0.5 - mx
                sigma = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                if sigma < 0.0 or sigma > thr:
                    continue
                raw = op * math.exp(-sigma)
                alpha = min(raw, MAX_ALPHA)
                t = t_cur[p] / (1.0 - alpha)
                w = alpha * t
                g0, g1, g2, g3 = grad[p, 0], grad[p, 1], grad[p, 2], grad[p, 3]
                s = g0 * r + g1 * gg + g2 * b + g3 * z
                d_r += w * g0
                d_g += w * g1
                d_bl += w * g2
                d_z += w * g3
                d_alpha = t * s + (grad[p, 4] * t_fin[p] - suffix[p]) / (1.0 - alpha)
                suffix[p] += w * s
                t_cur[p] = t
                if raw < MAX_ALPHA:
                    da = d_alpha * alpha  # dL/dsigma = -da; dL/dopacity = da / op
                    d_op += da / op
                    d_mx += da * (ca * dx + cb * dy)
                    d_my += da * (cb * dx + cc * dy)
                    d_a -= 0.5 * da * dx * dx
                    d_b -= da * dx * dy
                    d_c -= 0.5 * da * dy * dy
        gprm[g, 0], gprm[g, 1], gprm[g, 2], gprm[g, 3], gprm[g, 4] = d_mx, d_my, d_a, d_b, d_c
        gprm[g, 5], gprm[g, 6], gprm[g, 7], gprm[g, 8], gprm[g, 9] = d_op, d_r, d_g, d_bl, d_z


_compiled: dict[str, object] = {}


def _kernels():
    if not _compiled:
        if numba is None:
            raise RuntimeError(f"the numba backend needs numba ({_IMPORT_ERROR})")
        opts = {"nogil": True, "cache": True, "error_model": "numpy"}
        _compiled["fwd"] = numba.njit(**opts)(_forward_kernel)
        _compiled["bwd"] = numba.njit(**opts)(_backward_kernel)
    return _compiled["fwd"], _compiled["bwd"]


def _np(t: Tensor, dtype) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=dtype)


class _CompositeJit(torch.autograd.Function):
    @staticmethod
    def forward(ctx, params: Tensor, boxes: Tensor, image: Tensor, size: tuple[int, int, int], info: dict):
        """size = (width, height, number of images)."""
        fwd, _ = _kernels()
        width, height, num_images = size
        P = num_images * width * height
        prm, bx, im = _np(params, np.float64), _np(boxes, np.int64), _np(image, np.int64)
        out = np.zeros((P, 5))
        trans = np.ones(P)
        last = np.full(P, -1, dtype=np.int64)
        n_pairs = fwd(prm, bx, im, width, height, out, trans, last)
        ctx.state = (prm, bx, im, width, height, trans, last)
        ctx.like = (params.device, params.dtype)
        info["num_pairs"] = int(n_pairs)
        return torch.from_numpy(out).to(device=params.device, dtype=params.dtype)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):
        _, bwd = _kernels()
        prm, bx, im, width, height, trans, last = ctx.state
        gprm = np.zeros_like(prm)
        bwd(prm, bx, im, width, height, _np(grad, np.float64), trans, last, gprm)
        device, dtype = ctx.like
        return (
            torch.from_numpy(gprm).to(device=device, dtype=dtype),
            *([None] * 4),
        )


def composite_jit(
    params: Tensor,
    boxes: Tensor,
    image: Tensor,
    width: int,
    height: int,
    num_images: int,
    info: dict | None = None,
) -> Tensor:
    """params (G, 10) packed [mx, my, a, b, c, opacity, r, g, b, z] in (image, depth) order, boxes (G, 4)
    inclusive pixel boxes, image (G,) -> (P, 5) [C rgb, D, A] per pixel, differentiable in params."""
    if params.shape[0] == 0:
        return params.new_zeros(num_images * width * height, 5) + 0 * params.sum()
    size = (width, height, num_images)
    return _CompositeJit.apply(params, boxes, image, size, {} if info is None else info)
