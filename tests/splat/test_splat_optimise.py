"""Fitting randomly initialised Gaussians to a rendered target by gradient descent raises PSNR by > 10 dB."""

from __future__ import annotations

import torch

from gaudp.splat import rasterize
from gaudp.splat.scenes import random_gaussians, ring_cameras
from gaudp.types import Gaussians


def _psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(-10 * torch.log10(((a - b) ** 2).mean()))


def test_fit_random_gaussians_to_target_psnr_up_10db():
    torch.manual_seed(0)
    W, H = 32, 24
    cams = ring_cameras(2, W, H)
    bg = torch.tensor([1.0, 1.0, 1.0])
    target_g = random_gaussians(60, torch.Generator().manual_seed(0), extent=0.4, scale_range=(0.04, 0.12))
    target_g.opacities = 0.6 + 0.35 * target_g.opacities
    with torch.no_grad():
        target = rasterize(target_g, cams, W, H, background=bg).rgb

    init = random_gaussians(150, torch.Generator().manual_seed(1), extent=0.4, scale_range=(0.03, 0.06))
    means = init.means.clone().requires_grad_(True)
    quats = init.quats.clone().requires_grad_(True)
    log_s = init.scales.log().clone().requires_grad_(True)
    logit_o = torch.full_like(init.opacities, 0.0).requires_grad_(True)
    logit_c = torch.zeros_like(init.colors).requires_grad_(True)
    opt = torch.optim.Adam(
        [
            {"params": [means], "lr": 0.01},
            {"params": [quats, log_s], "lr": 0.02},
            {"params": [logit_o, logit_c], "lr": 0.05},
        ]
    )

    def render():
        g = Gaussians(
            means=means,
            quats=quats,
            scales=log_s.exp(),
            opacities=torch.sigmoid(logit_o),
            colors=torch.sigmoid(logit_c),
        )
        return rasterize(g, cams, W, H, background=bg).rgb

    with torch.no_grad():
        psnr0 = _psnr(render(), target)
    for _ in range(80):
        opt.zero_grad()
        loss = ((render() - target) ** 2).mean()
        loss.backward()
        opt.step()
    with torch.no_grad():
        psnr1 = _psnr(render(), target)
    print(f"PSNR {psnr0:.2f} -> {psnr1:.2f} dB")
    assert psnr1 - psnr0 > 10.0, (psnr0, psnr1)
