"""Binning: the (pixel, Gaussian) pairs that pass the support and alpha tests, sorted by pixel then depth.

Why per-pixel pairs and not 16x16 tiles: reconstructor Gaussians cover a few pixels, so a 16x16 tile list
evaluates ~100x more (pixel, Gaussian) combinations than contribute. Instead each Gaussian's pixel box is
evaluated densely in batches of equal box size (broadcasting, no gathers), survivors are compacted, and one
sort of packed int64 keys (pixel | depth rank | pair index) orders them. On CPU the sort goes through numpy,
whose SIMD sort of plain int64 keys is ~10x faster than torch.sort (measured: 3.6M keys 32 ms vs 0.33 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from gaudp.errors import BadInputError
from gaudp.splat.project import ALPHA_MIN, MAX_ALPHA, SIGMA_CUT

Tensor = torch.Tensor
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
