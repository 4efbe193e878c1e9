"""The first torch backend, frozen: the benchmark's "previous path" baseline (eager, before the CPU tuning).

Not used by `rasterize()`; `rasterize_v1()` renders exactly what the torch backend rendered at that point
(projection, pair binning, compositing with its hand-written backward), so benchmarks/rasterize.py can time
the tuned path against it in the same run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from gaudp.errors import BadInputError
from gaudp.types import Camera, Gaussians, quat_to_rotmat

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
    return Projected(
        means2d=means2d.reshape(n_img, N, 2),
        conics=conics.reshape(n_img, N, 3),
        depths=z.reshape(n_img, N),
        opacities=op.reshape(n_img, N),
        colors=colors[:, None].expand(B, V, N, 3).reshape(n_img, N, 3),
        boxes=boxes.reshape(n_img, N, 4),
        valid=valid.reshape(n_img, N),
    )


MAX_CANDIDATES = 1 << 23  # (Gaussian, window pixel) evaluations per batch in build_pairs


def _box_sizes(limit: int) -> list[int]:
    """Window sizes a box is padded to: exact up to 8 px, then ~25% steps."""
    sizes = list(range(1, 9))
    s = 8
    while s < limit:
        s = int(math.ceil(s * 1.25))
        sizes.append(s)
    return sizes


@dataclass
class Pairs:
    """Pairs in two orders. `pix`, `gid`, `alpha` are in pixel order (pixel, then depth front to back).

    `perm[i]` is the position of pixel-order pair i in candidate order, where pairs come in one run per
    Gaussian, Gaussians in the order `run_gid` with run lengths `run_len` (so per-Gaussian sums are one
    segment_reduce); `cand_loc` is the pixel's offset y * W + x inside its Gaussian's box (float), and
    `box_dx`/`box_dy` (G,) the box corner's pixel centre minus the 2D mean, so that `cand_delta()` gives the
    pixel-centre offsets without storing them.
    """

    pix: Tensor  # (n,) int64 global pixel id: image * H * W + y * W + x, ascending
    gid: Tensor  # (n,) int64 index into the depth-sorted Gaussian list
    alpha: Tensor  # (n,) clamped alpha
    perm: Tensor  # (n,) int64
    cand_gid: Tensor  # (n,) int64
    cand_loc: Tensor  # (n,) float, exact small integers
    run_gid: Tensor  # (G,) int64
    run_len: Tensor  # (G,) int64
    box_dx: Tensor  # (G,)
    box_dy: Tensor  # (G,)
    num_pixels: int
    width: int
    height: int

    @property
    def num(self) -> int:
        return int(self.pix.numel())

    def cand_delta(self) -> tuple[Tensor, Tensor]:
        """Pixel centre minus 2D mean (dx, dy) per pair, candidate order."""
        iy = torch.floor((self.cand_loc + 0.5) / self.width)
        ix = torch.addcmul(self.cand_loc, iy, torch.full_like(iy[:1], -self.width))
        dx = self.box_dx.index_select(0, self.cand_gid) + ix
        dy = self.box_dy.index_select(0, self.cand_gid) + iy
        return dx, dy


def _bits(n: int) -> int:
    return max(1, int(n - 1).bit_length())


def sort_keys(keys: Tensor) -> Tensor:
    """Sort int64 keys ascending. On CPU numpy's SIMD quicksort; elsewhere torch.sort."""
    if keys.device.type == "cpu":
        return torch.from_numpy(np.sort(keys.numpy(), kind="quicksort"))
    return torch.sort(keys).values


@torch.no_grad()
def build_pairs(
    means2d: Tensor,
    conics: Tensor,
    opacities: Tensor,
    boxes: Tensor,
    image: Tensor,
    width: int,
    height: int,
    num_images: int,
) -> Pairs:
    """Pairs for Gaussians listed in (image, depth) order: means2d (G, 2), conics (G, 3), opacities (G,),
    boxes (G, 4) int64 inclusive (x0, y0, x1, y1), image (G,) int64.

    A pair passes when 0 <= sigma <= min(4.5, ln(255 opacity)), i.e. inside 3 sigma and with
    opacity * exp(-sigma) >= 1/255, sigma being 0.5 * d^T conic d at the pixel centre (x + 0.5, y + 0.5).
    """
    dev, dt = means2d.device, means2d.dtype
    G = means2d.shape[0]
    HW = width * height
    P = num_images * HW
    box_dx = boxes[:, 0].to(dt) + 0.5 - means2d[:, 0]
    box_dy = boxes[:, 1].to(dt) + 0.5 - means2d[:, 1]
    if G == 0:
        e = torch.zeros(0, dtype=torch.long, device=dev)
        f = means2d.new_zeros(0)
        return Pairs(e, e, f, e, e, f, e, e, box_dx, box_dy, P, width, height)
    sizes = _box_sizes(max(width, height))
    ns = len(sizes)
    size_t = torch.tensor(sizes, device=dev)
    bw = boxes[:, 2] - boxes[:, 0] + 1
    bh = boxes[:, 3] - boxes[:, 1] + 1
    # Square windows by the longer side: few classes (per-class overhead) at ~10% padded evaluations.
    side = torch.searchsorted(size_t, torch.maximum(bw, bh))
    cls = side * ns + side
    order = torch.argsort(cls, stable=True)
    counts = torch.bincount(cls, minlength=ns * ns).tolist()
    thr = torch.clamp(torch.log(opacities / ALPHA_MIN), max=SIGMA_CUT)
    # Per-Gaussian columns in class order, so each class below is a slice (no per-class gathers).
    cols = torch.stack(
        [
            box_dx,
            box_dy,
            0.5 * conics[:, 0],
            conics[:, 1],
            0.5 * conics[:, 2],
            thr,
            opacities,
            bw.to(dt),
            bh.to(dt),
        ],
        1,
    )[order]
    out_alpha, out_loc, out_cnt = [], [], []
    chunks = []  # (first, count, window w, window h); chunks bound the (g, sh, sw) temporaries
    start = 0
    for k, cnt in enumerate(counts):
        sw, sh = sizes[k // ns], sizes[k % ns]
        step = max(1, MAX_CANDIDATES // (sw * sh))
        chunks += [(s, min(step, start + cnt - s), sw, sh) for s in range(start, start + cnt, step)]
        start += cnt
    inf = torch.tensor(float("inf"), dtype=dt, device=dev)
    for first, cnt, sw, sh in chunks:
        c = cols[first : first + cnt, :, None, None].unbind(1)  # each (g, 1, 1)
        arw = torch.arange(sw, device=dev, dtype=dt)
        arh = torch.arange(sh, device=dev, dtype=dt)[:, None]
        # Window cells beyond the real box get an infinite offset: their sigma is +inf or NaN, failing the test.
        dx = torch.where(arw < c[7], c[0] + arw, inf)  # (g, 1, sw)
        dy = torch.where(arh < c[8], c[1] + arh, inf)  # (g, sh, 1)
        sigma = torch.addcmul(c[2] * dx * dx + c[4] * dy * dy, c[3] * dx, dy)  # (g, sh, sw)
        keep = (sigma <= c[5]) & (sigma >= 0)
        out_alpha.append(torch.masked_select(c[6] * torch.exp(-sigma), keep))
        loc = arh * width + arw  # (sh, sw) exact integers in float
        out_loc.append(torch.masked_select(loc, keep))
        out_cnt.append(keep.sum((1, 2)))
    cand_alpha = torch.cat(out_alpha).clamp_(max=MAX_ALPHA)
    cand_loc = torch.cat(out_loc)
    per_gauss = torch.cat(out_cnt)
    cand_gid = torch.repeat_interleave(order, per_gauss)
    base = image * HW + boxes[:, 1] * width + boxes[:, 0]
    cand_pix = torch.repeat_interleave(base[order], per_gauss) + cand_loc.long()
    n = cand_gid.numel()
    pb, gb, qb = _bits(P), _bits(G), _bits(max(n, 1))
    if pb + gb + qb <= 63:
        keys = (cand_pix << (gb + qb)) | (cand_gid << qb)
        keys |= torch.arange(n, device=dev)
        keys = sort_keys(keys)
        perm = keys & ((1 << qb) - 1)
        gid = (keys >> qb) & ((1 << gb) - 1)
        pix = keys >> (gb + qb)
    elif pb + gb <= 63:
        keys, perm = torch.sort((cand_pix << gb) | cand_gid)
        gid = keys & ((1 << gb) - 1)
        pix = keys >> gb
    else:  # pragma: no cover - needs > 2^63 (pixel, Gaussian) combinations
        raise BadInputError(
            f"rasterize: {num_images} images x {G} Gaussians is too large for the torch backend; "
            "render fewer views per call"
        )
    return Pairs(
        pix=pix,
        gid=gid,
        alpha=cand_alpha[perm],
        perm=perm,
        cand_gid=cand_gid,
        cand_loc=cand_loc,
        run_gid=order,
        run_len=per_gauss,
        box_dx=box_dx,
        box_dy=box_dy,
        num_pixels=P,
        width=width,
        height=height,
    )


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


def _composite_torch(proj, width: int, height: int, info: dict, autograd_composite: bool) -> Tensor:
    n_img, N = proj.depths.shape
    dev = proj.depths.device
    key = torch.where(proj.valid, proj.depths.detach(), torch.full_like(proj.depths, float("inf")))
    order = torch.sort(key, dim=1, stable=True).indices  # (I, N) front to back per image
    vs = proj.valid.gather(1, order)
    flat = (order + torch.arange(n_img, device=dev)[:, None] * N)[vs]  # (G,) in (image, depth) order
    params = torch.cat(
        [proj.means2d, proj.conics, proj.opacities[..., None], proj.colors, proj.depths[..., None]], -1
    ).reshape(n_img * N, 10)[flat]
    boxes = proj.boxes.reshape(n_img * N, 4)[flat]
    image = torch.div(flat, N, rounding_mode="floor")
    det = params.detach()
    pairs = build_pairs(det[:, 0:2], det[:, 2:5], det[:, 5], boxes, image, width, height, n_img)
    info["num_gaussians_visible"] = int(flat.numel())
    info["num_pairs"] = int(pairs.pix.numel())
    return composite_autograd(params, pairs) if autograd_composite else composite(params, pairs)


def rasterize_v1(gaussians: Gaussians, cameras: Camera, width: int, height: int, near: float = 0.01,
                 far: float = 100.0) -> tuple[Tensor, Tensor, Tensor, dict]:
    """rgb (B, V, H, W, 3) on black, depth (B, V, H, W), alpha (B, V, H, W), info; the v1 torch path."""
    from gaudp.splat.api import DEPTH_EPS, _prepare

    g, K, cfw, _bg, B, V = _prepare(gaussians, cameras, width, height, near, far, None)
    proj = project(g.means, g.quats, g.scales, g.opacities, g.colors, K, cfw, width, height, near, far)
    info: dict = {"backend": "torch-v1"}
    out = _composite_torch(proj, width, height, info, False).reshape(B, V, height, width, 5)
    A = out[..., 4]
    return out[..., :3], out[..., 3] / A.clamp_min(DEPTH_EPS), A, info
