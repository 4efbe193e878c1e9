"""Bad input fails with BadInputError naming the argument and the expected shape."""

from __future__ import annotations

import pytest
import torch

from gaudp.errors import BadInputError
from gaudp.splat import rasterize
from gaudp.splat.scenes import random_gaussians, ring_cameras
from gaudp.types import Camera


@pytest.fixture()
def scene():
    return random_gaussians(10, torch.Generator().manual_seed(0)), ring_cameras(2, 8, 6)


def test_bad_k_shape(scene):
    g, cams = scene
    with pytest.raises(
        BadInputError, match=r"cameras\.K must be \(V, 3, 3\) or \(B, V, 3, 3\), got \(2, 4, 4\)"
    ):
        rasterize(
            g, Camera(K=torch.zeros(2, 4, 4), world_from_cam=cams.world_from_cam, width=8, height=6), 8, 6
        )
    with pytest.raises(BadInputError, match=r"world_from_cam must be"):
        rasterize(g, Camera(K=cams.K, world_from_cam=torch.zeros(2, 3, 4), width=8, height=6), 8, 6)
    with pytest.raises(BadInputError, match="disagree on the number of views"):
        rasterize(g, Camera(K=cams.K[:1], world_from_cam=cams.world_from_cam, width=8, height=6), 8, 6)
    with pytest.raises(BadInputError, match="batch 3 but gaussians have batch 1"):
        rasterize(
            g,
            Camera(
                K=cams.K.expand(3, 2, 3, 3),
                world_from_cam=cams.world_from_cam.expand(3, 2, 4, 4),
                width=8,
                height=6,
            ),
            8,
            6,
        )


def test_zero_size_and_bad_planes(scene):
    g, cams = scene
    for w, h in ((0, 6), (8, 0), (-1, 6)):
        with pytest.raises(BadInputError, match="must be a positive int"):
            rasterize(g, cams, w, h)
    with pytest.raises(BadInputError, match="0 < near < far"):
        rasterize(g, cams, 8, 6, near=1.0, far=0.5)


def test_non_finite_values(scene):
    g, cams = scene
    g.means[0, 3, 1] = float("nan")
    with pytest.raises(BadInputError, match=r"gaussians\.means has non-finite values \(shape \(1, 10, 3\)\)"):
        rasterize(g, cams, 8, 6)
    g2 = random_gaussians(5, torch.Generator().manual_seed(1))
    wfc = cams.world_from_cam.clone()
    wfc[0, 0, 3] = float("inf")
    with pytest.raises(BadInputError, match=r"cameras\.world_from_cam has non-finite"):
        rasterize(g2, Camera(K=cams.K, world_from_cam=wfc, width=8, height=6), 8, 6)


def test_mismatched_gaussian_shapes_and_ranges(scene):
    g, cams = scene
    g.opacities = g.opacities * 3
    with pytest.raises(BadInputError, match=r"opacities must lie in \[0, 1\]"):
        rasterize(g, cams, 8, 6)
    with pytest.raises(BadInputError, match="background must be"):
        rasterize(random_gaussians(3, torch.Generator()), cams, 8, 6, background=torch.zeros(4))
    with pytest.raises(BadInputError, match="does not broadcast"):
        rasterize(random_gaussians(3, torch.Generator()), cams, 8, 6, background=torch.zeros(5, 3))
    with pytest.raises(BadInputError, match="backend must be one of"):
        rasterize(random_gaussians(3, torch.Generator()), cams, 8, 6, backend="vulkan")
    with pytest.raises(BadInputError, match="gsplat"):
        rasterize(random_gaussians(3, torch.Generator()), cams, 8, 6, backend="gsplat")


def test_empty_scene_and_everything_culled_is_fine(scene):
    _, cams = scene
    g = random_gaussians(0, torch.Generator())
    out = rasterize(g, cams, 8, 6, background=torch.tensor([0.2, 0.4, 0.6]))
    assert out.rgb.shape == (1, 2, 6, 8, 3) and torch.allclose(out.rgb[..., 1], torch.full((1, 2, 6, 8), 0.4))
    g = random_gaussians(5, torch.Generator().manual_seed(0))
    g.means = g.means + torch.tensor([0.0, 0.0, 50.0])  # all far above: off-screen
    g.means.requires_grad_(True)
    out = rasterize(g, cams, 8, 6)
    out.rgb.sum().backward()
    assert out.alpha.max() == 0 and torch.isfinite(g.means.grad).all()
