"""PSNR / SSIM against closed-form values and an independent scipy re-implementation of skimage's SSIM."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter

from gaudp.errors import BadInputError
from gaudp.recon.metrics import depth_abs_error, lpips_status, psnr, ssim


def _skimage_ssim_reference(x: np.ndarray, y: np.ndarray) -> float:
    """skimage.metrics.structural_similarity(gaussian_weights=True, channel_axis=0, data_range=1) by hand."""
    vals = []
    for c in range(x.shape[0]):
        a, b = x[c].astype(np.float64), y[c].astype(np.float64)
        filt = lambda t: gaussian_filter(t, sigma=1.5, truncate=3.5, mode="reflect")  # noqa: E731
        n = 11 * 11
        cov_norm = n / (n - 1)
        ux, uy = filt(a), filt(b)
        vx = cov_norm * (filt(a * a) - ux * ux)
        vy = cov_norm * (filt(b * b) - uy * uy)
        vxy = cov_norm * (filt(a * b) - ux * uy)
        c1, c2 = 0.01**2, 0.03**2
        s = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux**2 + uy**2 + c1) * (vx + vy + c2))
        vals.append(s[5:-5, 5:-5].mean())
    return float(np.mean(vals))


def test_psnr_identical_is_inf_and_constant_shift_is_closed_form():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, 16, 20, generator=g) * 0.8
    assert torch.isinf(psnr(x, x)).all()
    for c in (0.1, 0.05, 0.01):
        got = psnr(x + c, x)
        assert torch.allclose(got, torch.full_like(got, -20 * math.log10(c)), atol=1e-3)


def test_psnr_clips_to_unit_range():
    x = torch.zeros(1, 3, 8, 8)
    assert torch.isinf(psnr(x - 5.0, x)).all()
    assert psnr(x + 2.0, x).item() == pytest.approx(0.0, abs=1e-6)


def test_ssim_identical_is_one():
    x = torch.rand(3, 3, 24, 30, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(ssim(x, x), torch.ones(3), atol=1e-6)


def test_ssim_constant_shift_of_flat_image_closed_form():
    a, c = 0.4, 0.2
    x = torch.full((1, 3, 16, 16), a)
    c1 = 0.01**2
    expected = (2 * a * (a + c) + c1) / (a * a + (a + c) ** 2 + c1)
    assert ssim(x + c, x).item() == pytest.approx(expected, abs=1e-6)


def test_ssim_matches_scipy_reference_on_textured_images():
    rng = np.random.default_rng(2)
    x = rng.random((3, 32, 40))
    y = np.clip(x + 0.1 * rng.standard_normal(x.shape) + 0.05, 0, 1)
    ours = ssim(torch.tensor(y)[None], torch.tensor(x)[None]).item()
    assert ours == pytest.approx(_skimage_ssim_reference(y, x), abs=1e-6)
    assert 0.0 < ours < 0.99


def test_depth_error_ignores_invalid_pixels():
    gt = torch.tensor([[1.0, 2.0], [0.0, float("inf")]])
    pred = torch.tensor([[1.1, 2.3], [5.0, 5.0]])
    assert depth_abs_error(pred, gt) == pytest.approx(0.1, abs=1e-6)


def test_metrics_reject_mismatched_shapes():
    with pytest.raises(BadInputError, match="psnr"):
        psnr(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 9))
    with pytest.raises(BadInputError, match="ssim"):
        ssim(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 8))


def test_lpips_status_names_a_reason():
    st = lpips_status()
    assert isinstance(st.available, bool) and st.reason


def test_curves_png_from_metrics(tmp_path):
    import json

    from PIL import Image

    from gaudp.recon.curves import plot_curves, smooth

    rows = [
        {"step": i + 1, "l_rgb": 0.1 / (i + 1), **({"psnr_heldout": 10 + i} if i % 2 else {})}
        for i in range(30)
    ]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = plot_curves(tmp_path, tmp_path / "c.png", keys=("l_rgb", "psnr_heldout", "l_depth"))
    assert Image.open(out).size == (3 * 360, 200)
    s = smooth(np.array([1.0, np.nan, 3.0, 5.0]), window=2)
    assert np.allclose(s, [1.0, 1.0, 3.0, 4.0])  # trailing windows of 2, NaN skipped
    with pytest.raises(BadInputError, match="metrics.jsonl"):
        plot_curves(tmp_path / "nope", tmp_path / "d.png")
