"""Binning: the (pixel, Gaussian) pairs that pass the support and alpha tests, sorted by pixel then depth.

Why per-pixel pairs and not 16x16 tiles: reconstructor Gaussians cover a few pixels, so a 16x16 tile list
evaluates ~100x more (pixel, Gaussian) combinations than contribute. Instead each Gaussian's pixel box is
evaluated densely in batches of equal box size (broadcasting, no gathers), survivors are compacted, and one
sort of packed int64 keys (pixel | depth rank | pair index) orders them. On CPU the sort goes through numpy,
whose SIMD sort of plain int64 keys is ~10x faster than torch.sort (measured: 3.6M keys 32 ms vs 0.33 s).

Within a box-size class Gaussians are ordered by 8x8 screen tile, so that "candidate order" (one run of pairs
per Gaussian) is spatially coherent: the permutation between pixel order and candidate order then moves data
within a cache-sized window instead of across the whole pair list (a random 1-D gather of 2.7M floats costs
~20 ms on this CPU, a local one ~3 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from gaudp.errors import BadInputError
from gaudp.splat.project import ALPHA_MIN, MAX_ALPHA, SIGMA_CUT

Tensor = torch.Tensor
MAX_CANDIDATES = 1 << 22  # (Gaussian, window pixel) evaluations per batch in build_pairs (float32-exact)
TILE = 8  # screen tile (pixels) for the spatial order of Gaussians within a box-size class


def split_flat_index(flat: Tensor, cells: int) -> tuple[Tensor, Tensor]:
    """Flat window indices (N,) -> (row, cell) = (flat // cells, flat % cells), by float32 division (faster
    than integer division on CPU). Exact, because every flat index is < MAX_CANDIDATES = 2^22 and lies
    >= 0.5 / cells away from a multiple of cells."""
    ff = flat.to(torch.float32)
    row_f = torch.floor((ff + 0.5) / float(cells))
    cell = torch.addcmul(ff, row_f, torch.full_like(ff[:1], -float(cells))).long()
    return row_f.long(), cell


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
    segment_reduce); `cand_dx`/`cand_dy` are the pixel-centre minus 2D-mean offsets in candidate order.
    """

    pix: Tensor  # (n,) int64 global pixel id: image * H * W + y * W + x, ascending
    gid: Tensor  # (n,) int64 index into the depth-sorted Gaussian list
    alpha: Tensor  # (n,) clamped alpha
    perm: Tensor  # (n,) int64
    cand_dx: Tensor  # (n,) float
    cand_dy: Tensor  # (n,) float
    run_gid: Tensor  # (G,) int64
    run_len: Tensor  # (G,) int64
    num_pixels: int
    width: int
    height: int

    @property
    def num(self) -> int:
        return int(self.pix.numel())


def _bits(n: int) -> int:
    return max(1, int(n - 1).bit_length())


def sort_keys(keys: Tensor) -> Tensor:
    """Sort int64 keys ascending. On CPU numpy's SIMD quicksort; elsewhere torch.sort."""
    if keys.device.type == "cpu":
        return torch.from_numpy(np.sort(keys.numpy(), kind="quicksort"))
    return torch.sort(keys).values


def flat_nonzero(mask: Tensor) -> Tensor:
    """Ascending flat indices of True entries (int64). numpy on CPU (~8x faster than torch.nonzero there)."""
    if mask.device.type == "cpu":
        return torch.from_numpy(np.flatnonzero(mask.numpy()))
    return torch.nonzero(mask.reshape(-1)).squeeze(1)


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
    if G == 0:
        e = torch.zeros(0, dtype=torch.long, device=dev)
        f = means2d.new_zeros(0)
        return Pairs(e, e, f, e, f, f, e, e, P, width, height)
    box_dx = boxes[:, 0].to(dt) + 0.5 - means2d[:, 0]
    box_dy = boxes[:, 1].to(dt) + 0.5 - means2d[:, 1]
    sizes = _box_sizes(max(width, height))
    ns = len(sizes)
    size_t = torch.tensor(sizes, device=dev)
    bw = boxes[:, 2] - boxes[:, 0] + 1
    bh = boxes[:, 3] - boxes[:, 1] + 1
    # Square windows by the longer side: few classes (per-class overhead) at ~10% padded evaluations.
    side = torch.searchsorted(size_t, torch.maximum(bw, bh))
    counts = torch.bincount(side, minlength=ns).tolist()
    ntx, nty = -(-width // TILE), -(-height // TILE)
    tile = (image * nty + boxes[:, 1] // TILE) * ntx + boxes[:, 0] // TILE
    order = torch.argsort(side * (num_images * nty * ntx) + tile, stable=True)  # depth order kept in a tile
    thr = torch.clamp(torch.log(opacities / ALPHA_MIN), max=SIGMA_CUT)
    n_bound = int((bw * bh).sum())  # no more pairs than box pixels
    pb, gb, qb = _bits(P), _bits(G), _bits(max(n_bound, 1))
    with_index = pb + gb + qb <= 63  # else the pair index is not packed and torch.sort returns it
    if not with_index:
        qb = 0
        if pb + gb > 63:  # pragma: no cover - needs > 2^63 (pixel, Gaussian) combinations
            raise BadInputError(
                f"rasterize: {num_images} images x {G} Gaussians is too large for the torch backend; "
                "render fewer views per call"
            )
    s_pix = gb + qb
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
    # Key of each Gaussian's box corner: (pixel << s_pix) | (depth rank << qb); a pair adds loc << s_pix.
    gkey = (
        ((image * HW + boxes[:, 1] * width + boxes[:, 0]) << s_pix) | (torch.arange(G, device=dev) << qb)
    )[order]
    chunks = []  # (first, count, window side); chunks bound the (g, s, s) temporaries
    start = 0
    for k, cnt in enumerate(counts):
        s = sizes[k]
        step = max(1, MAX_CANDIDATES // (s * s))
        chunks += [(f, min(step, start + cnt - f), s) for f in range(start, start + cnt, step)]
        start += cnt
    out_key, out_alpha, out_dx, out_dy, out_cnt = [], [], [], [], []
    inf = torch.tensor(float("inf"), dtype=dt, device=dev)
    lx_tab, ly_tab, loc_tab = {}, {}, {}  # per window side: cell -> x, y offset and packed key offset
    for s in {c[2] for c in chunks}:
        cell = torch.arange(s * s, device=dev)
        ly, lx = cell // s, cell % s
        lx_tab[s], ly_tab[s], loc_tab[s] = lx.to(dt), ly.to(dt), (ly * width + lx) << s_pix
    n_done = 0
    for first, cnt, s in chunks:
        c = cols[first : first + cnt, :, None, None].unbind(1)  # each (g, 1, 1)
        ar = torch.arange(s, device=dev, dtype=dt)
        # Window cells beyond the real box get an infinite offset: their sigma is +inf or NaN, failing the test.
        dx = torch.where(ar < c[7], c[0] + ar, inf)  # (g, 1, s)
        dy = torch.where(ar[:, None] < c[8], c[1] + ar[:, None], inf)  # (g, s, 1)
        sigma = torch.addcmul(c[2] * dx * dx + c[4] * dy * dy, c[3] * dx, dy)  # (g, s, s)
        keep = (sigma <= c[5]) & (sigma >= 0)
        flat = flat_nonzero(keep)
        rows, cell = split_flat_index(flat, s * s)
        sig = sigma.reshape(-1).index_select(0, flat)
        cc = cols[first : first + cnt]
        out_alpha.append(torch.exp(-sig).mul_(cc[:, 6].index_select(0, rows)))
        out_dx.append(cc[:, 0].index_select(0, rows) + lx_tab[s].index_select(0, cell))
        out_dy.append(cc[:, 1].index_select(0, rows) + ly_tab[s].index_select(0, cell))
        k = gkey[first : first + cnt].index_select(0, rows) + loc_tab[s].index_select(0, cell)
        if with_index:
            k += torch.arange(n_done, n_done + flat.numel(), device=dev)
        out_key.append(k)
        out_cnt.append(torch.bincount(rows, minlength=cnt))
        n_done += flat.numel()
    cand_alpha = torch.cat(out_alpha).clamp_(max=MAX_ALPHA)
    if with_index:
        keys = sort_keys(torch.cat(out_key))
        perm = keys & ((1 << qb) - 1)
    else:
        keys, perm = torch.sort(torch.cat(out_key))
    gid = (keys >> qb) & ((1 << gb) - 1)
    pix = keys >> s_pix
    return Pairs(
        pix=pix,
        gid=gid,
        alpha=cand_alpha.index_select(0, perm),
        perm=perm,
        cand_dx=torch.cat(out_dx),
        cand_dy=torch.cat(out_dy),
        run_gid=order,
        run_len=torch.cat(out_cnt),
        num_pixels=P,
        width=width,
        height=height,
    )
