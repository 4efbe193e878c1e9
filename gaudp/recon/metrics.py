"""Image and depth metrics for reconstruction, defined as NoPoSplat's evaluation does.

PSNR clips to [0, 1] and averages per-image values; SSIM is skimage's `structural_similarity` with
`gaussian_weights=True, win_size=11, sigma=1.5, data_range=1` (sample-covariance normalisation, mean
over the interior where the whole window fits); LPIPS (gaudp.recon.perceptual, re-exported here) runs
only from weights already on disk: otherwise it is reported unavailable, never replaced.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from gaudp.errors import BadInputError
from gaudp.recon.perceptual import VGG16_WEIGHTS, Lpips, LpipsStatus, load_lpips, lpips_status

__all__ = [
    "VGG16_WEIGHTS",
    "Lpips",
    "LpipsStatus",
    "depth_abs_error",
    "load_lpips",
    "lpips_status",
    "psnr",
    "ssim",
    "summarize",
]


def _check_pair(pred: Tensor, target: Tensor, name: str) -> None:
    if pred.shape != target.shape or pred.dim() < 3 or pred.shape[-3] != 3:
        raise BadInputError(
            f"{name}: expected two (..., 3, H, W) images of one shape, got "
            f"{tuple(pred.shape)} and {tuple(target.shape)}"
        )


def psnr(pred: Tensor, target: Tensor) -> Tensor:
    """Per-image PSNR in dB, (..., 3, H, W) -> (...). Identical images give +inf."""
    _check_pair(pred, target, "psnr")
    mse = ((pred.clamp(0, 1) - target.clamp(0, 1)) ** 2).flatten(-3).mean(-1)
    return -10 * torch.log10(mse)


def _gaussian_window(sigma: float, truncate: float, dtype, device) -> Tensor:
    radius = int(truncate * sigma + 0.5)
    x = torch.arange(-radius, radius + 1, dtype=dtype, device=device)
    w = torch.exp(-0.5 * (x / sigma) ** 2)
    return w / w.sum()


def ssim(pred: Tensor, target: Tensor, data_range: float = 1.0, sigma: float = 1.5) -> Tensor:
    """Per-image SSIM, (..., 3, H, W) -> (...), matching skimage (gaussian_weights=True, win 11)."""
    _check_pair(pred, target, "ssim")
    lead, (c, h, w) = pred.shape[:-3], pred.shape[-3:]
    x = pred.reshape(-1, 1, h, w).double()
    y = target.reshape(-1, 1, h, w).double()
    g = _gaussian_window(sigma, 3.5, x.dtype, x.device)
    win = g.numel()
    if h < win or w < win:
        raise BadInputError(f"ssim: images must be at least {win}x{win}, got {h}x{w}")

    def filt(t: Tensor) -> Tensor:  # separable, 'valid' = skimage's interior crop
        t = F.conv2d(t, g.view(1, 1, -1, 1))
        return F.conv2d(t, g.view(1, 1, 1, -1))

    cov_norm = win * win / (win * win - 1.0)
    ux, uy = filt(x), filt(y)
    vx = cov_norm * (filt(x * x) - ux * ux)
    vy = cov_norm * (filt(y * y) - uy * uy)
    vxy = cov_norm * (filt(x * y) - ux * uy)
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    s = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    per_channel = s.flatten(1).mean(-1).reshape(-1, c)
    return per_channel.mean(-1).reshape(lead).to(pred.dtype)


def depth_abs_error(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> float:
    """Median |pred - target| in metres over pixels with finite positive target depth (and `mask`)."""
    if pred.shape != target.shape:
        raise BadInputError(f"depth: shapes differ, {tuple(pred.shape)} vs {tuple(target.shape)}")
    valid = torch.isfinite(target) & (target > 0) & torch.isfinite(pred)
    if mask is not None:
        valid &= mask.bool()
    if not valid.any():
        return float("nan")
    return float((pred[valid] - target[valid]).abs().median())


def summarize(values: list[float]) -> float:
    """Mean of finite values (identical images give inf PSNR; they are reported, not averaged)."""
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else float("nan")
