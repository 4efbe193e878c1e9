"""The compiled "numba" CPU backend against the torch backend on dense, reconstructor-like scenes, plus backend choice."""

from __future__ import annotations

import threading

import pytest
import torch

from gaudp.errors import BadInputError
from gaudp.splat import rasterize
from gaudp.splat.scenes import pixel_aligned_gaussians, random_gaussians, ring_cameras
from gaudp.types import Gaussians

W, H = 32, 24


def _render_and_grads(g: Gaussians, cams, backend: str):
    p = {k: v.clone().requires_grad_(True) for k, v in g.as_dict().items()}
    out = rasterize(Gaussians(**p), cams, W, H, background=torch.tensor([0.2, 0.4, 0.6]), backend=backend)
    w = torch.linspace(0.5, 1.5, out.rgb.numel()).reshape(out.rgb.shape)
    ((out.rgb * w).sum() + 0.1 * (out.depth * out.alpha).sum() + out.alpha.sum()).backward()
    return out, {k: v.grad for k, v in p.items()}


@pytest.mark.parametrize("kind", ["pixel_aligned", "opaque_random"])
def test_numba_matches_torch_outputs_and_gradients(kind):
    gen = torch.Generator().manual_seed(7)
    cams = ring_cameras(3, W, H)
    if kind == "pixel_aligned":  # many pairs per pixel: the early stop and the 0.99 clamp are both hit
        g = pixel_aligned_gaussians(ring_cameras(2, W, H), gen).flatten(1)
    else:
        g = random_gaussians(300, gen, batch=2, scale_range=(0.01, 0.3))
        g.opacities = 0.5 + 0.5 * g.opacities  # up to opaque: the clamp
    a, ga = _render_and_grads(g, cams, "numba")
    b, gb = _render_and_grads(g, cams, "torch")
    assert a.info["backend"] == "numba" and a.info["num_pairs"] == b.info["num_pairs"] > 0
    for x, y in ((a.rgb, b.rgb), (a.depth * a.alpha, b.depth * b.alpha), (a.alpha, b.alpha)):
        assert (x - y).abs().max() <= 1e-5
    assert (a.alpha >= 0.999).any() or kind == "opaque_random"  # the early stop is really exercised
    for k, x in ga.items():
        y = gb[k]
        assert y.abs().max() > 0, k
        assert (x - y).abs().max() <= 1e-4 * float(y.abs().max()) + 1e-6, (k, float((x - y).abs().max()))


def test_auto_picks_numba_on_cpu_and_numba_refuses_other_devices():
    cams = ring_cameras(1, 8, 6)
    g = random_gaussians(5, torch.Generator().manual_seed(0))
    assert rasterize(g, cams, 8, 6).info["backend"] == "numba"
    if torch.cuda.is_available():
        with pytest.raises(BadInputError, match="numba"):
            rasterize(g.to("cuda"), cams, 8, 6, backend="numba")


def test_numba_empty_and_no_grad():
    cams = ring_cameras(1, 8, 6)
    g = random_gaussians(5, torch.Generator().manual_seed(0))
    g.means = g.means + torch.tensor([0.0, 0.0, 100.0])  # all beyond far
    out = rasterize(g, cams, 8, 6, far=10.0, backend="numba")
    assert out.alpha.abs().max() == 0 and out.info["num_gaussians_visible"] == 0
    with torch.no_grad():
        out = rasterize(random_gaussians(20, torch.Generator().manual_seed(1)), cams, 8, 6, backend="numba")
    assert out.alpha.max() > 0


def test_numba_concurrent_calls_from_threads_agree():
    """The kernels hold no state between calls: renders from several threads at once equal a serial one."""
    cams = ring_cameras(2, W, H)
    scenes = [random_gaussians(200, torch.Generator().manual_seed(s)) for s in range(4)]
    serial = [rasterize(g, cams, W, H, backend="numba").rgb for g in scenes]
    results: dict[int, torch.Tensor] = {}

    def work(i: int) -> None:
        results[i] = rasterize(scenes[i], cams, W, H, backend="numba").rgb

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, ref in enumerate(serial):
        assert torch.equal(results[i], ref)
