import math

import numpy as np
import pytest
import torch

from gaudp.types import Camera, Gaussians, intrinsics_from_fov, quat_to_rotmat, rotmat_to_quat


def _random_gaussians(shape=(2, 5), seed=0) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(*shape, 4, generator=g)
    return Gaussians(
        means=torch.randn(*shape, 3, generator=g),
        quats=q / q.norm(dim=-1, keepdim=True),
        scales=torch.rand(*shape, 3, generator=g) * 0.1 + 0.01,
        opacities=torch.rand(*shape, generator=g),
        colors=torch.rand(*shape, 3, generator=g),
    )


def test_quat_rotmat_round_trip():
    q = torch.randn(100, 4, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    q = q * torch.where(q[:, :1] < 0, -1.0, 1.0)
    R = quat_to_rotmat(q)
    assert torch.allclose(
        R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(100, 3, 3), atol=1e-10
    )
    assert torch.allclose(rotmat_to_quat(R), q, atol=1e-8)


def test_quat_known_rotation():
    # 90 degrees about z, wxyz
    q = torch.tensor([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    R = quat_to_rotmat(q)
    assert torch.allclose(R @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]), atol=1e-6)


def test_gaussians_shape_validation_names_field():
    g = _random_gaussians()
    with pytest.raises(ValueError, match="quats"):
        Gaussians(g.means, g.quats[..., :3], g.scales, g.opacities, g.colors)
    with pytest.raises(ValueError, match="opacities"):
        Gaussians(g.means, g.quats, g.scales, g.opacities[..., None], g.colors)


def test_covariance_is_rotated_diag():
    g = _random_gaussians((7,))
    cov = g.covariances()
    R = g.rotmats()
    expect = R @ torch.diag_embed(g.scales**2) @ R.transpose(-1, -2)
    assert torch.allclose(cov, expect, atol=1e-6)


def test_transform_moves_means_and_rotates_covariances():
    g = _random_gaussians((3, 4)).to(dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = quat_to_rotmat(torch.tensor([0.3, 0.1, -0.5, 0.8], dtype=torch.float64))
    T[:3, 3] = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    h = g.transform(T, frame="world")
    assert h.frame == "world"
    assert torch.allclose(h.means, g.means @ T[:3, :3].T + T[:3, 3], atol=1e-10)
    assert torch.allclose(h.covariances(), T[:3, :3] @ g.covariances() @ T[:3, :3].T, atol=1e-10)
    back = h.transform(torch.linalg.inv(T))
    assert torch.allclose(back.means, g.means, atol=1e-10)


def test_view_grid_and_flatten():
    g = _random_gaussians((2, 3, 4, 5))
    v1 = g.view_grid(1)
    assert v1.batch_shape == (2, 4, 5)
    assert torch.equal(v1.means, g.means[:, 1])
    flat = g.flatten(1)
    assert flat.batch_shape == (2, 60)
    assert torch.equal(flat.means[:, 20:40].reshape(2, 4, 5, 3), v1.means)
    with pytest.raises(ValueError, match="pixel-aligned"):
        flat.view_grid(0)


def test_numpy_round_trip():
    g = _random_gaussians()
    h = Gaussians.from_numpy(g.to_numpy(), frame="cam0")
    assert h.frame == "cam0"
    assert torch.equal(h.colors, g.colors)


def test_camera_projection_and_fov():
    K = intrinsics_from_fov(math.pi / 2, 320, 240)
    assert K[0, 0] == pytest.approx(120.0) and K[0, 2] == 160 and K[1, 2] == 120
    cam = Camera(K=K, world_from_cam=np.eye(4), width=320, height=240)
    uv, z = cam.project(np.array([[0.0, 0.0, 2.0], [1.0, 0.5, 1.0]]))
    assert np.allclose(uv[0], [160, 120]) and z[0] == 2.0
    assert np.allclose(uv[1], [160 + 120, 120 + 60])
