"""Small parts: EMA decay schedule, scheduler settings, point clouds (back-projection, crop, FPS)."""

from __future__ import annotations

import math

import pytest
import torch

from gaudp.policy.config import make_policy_config
from gaudp.policy.diffusion import flush_denormals, make_scheduler
from gaudp.policy.ema import EMA, ema_decay
from gaudp.policy.encoders import PointMLP, ResNet18GN
from gaudp.policy.pointcloud import backproject, farthest_point_sample, make_point_cloud


def test_ema_decay_schedule():
    assert ema_decay(0) == 0.0 and ema_decay(1) == 0.0
    assert ema_decay(10_001) == pytest.approx(0.999, abs=1e-6)
    assert ema_decay(10**9) == 0.9999
    model = torch.nn.Linear(2, 2)
    ema = EMA(model)
    with torch.no_grad():
        model.weight.add_(1.0)
    ema.update(model)  # decay 0 at the first update: the shadow becomes the weights
    assert torch.equal(ema.shadow["weight"], model.weight)


def test_scheduler_settings():
    dp = make_policy_config("dp", "paper").diffusion
    s = make_scheduler(dp)
    assert type(s).__name__ == "DDPMScheduler"
    c = s.config
    assert (c.num_train_timesteps, c.beta_schedule, c.variance_type, c.clip_sample, c.prediction_type) == (
        100,
        "squaredcos_cap_v2",
        "fixed_small",
        True,
        "epsilon",
    )
    ac = s.alphas_cumprod
    assert ac[0] > 0.99 and ac[-1] < 1e-3 and (ac[1:] < ac[:-1]).all()
    d3 = make_policy_config("dp3", "paper").diffusion
    s3 = make_scheduler(d3)
    assert type(s3).__name__ == "DDIMScheduler" and s3.config.prediction_type == "sample"
    assert d3.num_inference_steps == 10 and s3.config.set_alpha_to_one


def test_flush_denormals_zeroes_subnormals():
    """Rollouts call it (PolicySource): subnormal activations otherwise take the CPU's slow paths."""
    if not flush_denormals():
        pytest.skip("this CPU has no flush-to-zero mode")
    subnormal = torch.tensor([1e-39], dtype=torch.float32)  # below float32's smallest normal (1.2e-38)
    assert (subnormal * 1.0).item() == 0.0
    assert (torch.tensor([1e-37]) * 1.0).item() > 0  # normal numbers are untouched


def test_encoder_sizes():
    with torch.device("meta"):
        assert sum(p.numel() for p in ResNet18GN(64).parameters()) == 11_176_512
        assert sum(p.numel() for p in PointMLP(3, 64).parameters()) == 59_072
        assert sum(p.numel() for p in PointMLP(6, 64).parameters()) == 207_232


def test_backproject_inverts_projection():
    K = torch.tensor([[20.0, 0, 8], [0, 20.0, 6], [0, 0, 1]])
    pose = torch.eye(4)
    pose[:3, 3] = torch.tensor([0.1, -0.2, 0.3])
    depth = torch.full((1, 1, 12, 16), 2.0)
    xyz = backproject(depth, K[None, None], pose[None, None])
    cam = xyz - pose[:3, 3]
    uv = (cam @ K.T)[..., :2] / cam[..., 2:]
    assert torch.allclose(uv[0, 0, 3, 5], torch.tensor([5.5, 3.5]), atol=1e-4)


def test_fps_picks_far_points_and_skips_invalid_ones():
    # by hand, on a line: start at the first valid point (x 3), then 10 (7 away), 0 (3 from its nearest
    # pick), 8 (2); the invalid point at x 100, farthest of all, is never picked
    line = torch.tensor([3.0, 0.0, 10.0, 4.0, 8.0, 100.0])
    xyz = torch.stack([line, torch.zeros(6), torch.zeros(6)], -1)[None]
    valid = torch.tensor([[True] * 5 + [False]])
    assert farthest_point_sample(xyz, valid, 4).tolist() == [[0, 2, 1, 4]]
    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(2, 500, 3, generator=g)
    valid = xyz[..., 0] < 0.5
    idx = farthest_point_sample(xyz, valid, 32)
    for b in range(2):
        assert valid[b, idx[b]].all() and len(set(idx[b].tolist())) == 32
    # every unpicked valid point is closer to the picks than the picks' own minimum spacing (FPS property)
    picked = xyz[0, idx[0]]
    spacing = torch.cdist(picked, picked).fill_diagonal_(math.inf).min()
    others = xyz[0, valid[0]]
    assert torch.cdist(others, picked).min(dim=1).values.max() <= spacing + 1e-6

    K = torch.tensor([[10.0, 0, 8], [0, 10.0, 6], [0, 0, 1]]).expand(1, 2, 3, 3)
    pose = torch.eye(4).expand(1, 2, 4, 4)
    depth = torch.rand(1, 2, 12, 16, generator=g) + 0.5
    pts = make_point_cloud(depth, K, pose, 64, (-1, -1, 0.5), (1, 1, 1.0), rgb=torch.rand(1, 2, 3, 12, 16))
    assert pts.shape == (1, 64, 6) and (pts[..., 2] < 1.0).all() and (pts[..., 2] > 0.5).all()
    empty = make_point_cloud(depth, K, pose, 8, (5, 5, 5), (6, 6, 6))
    assert torch.equal(empty, torch.zeros(1, 8, 3))


def test_prefuse_fast_path_equals_its_convolutions():
    import torch

    from gaudp.policy.encoders import PrefuseConv

    torch.manual_seed(0)
    m = PrefuseConv(14, 16, 1)
    image, grid = torch.rand(3, 3, 8, 10), torch.randn(3, 14, 8, 10)
    fast = m(image, grid)
    ref = image + m.net(torch.cat([image, grid], dim=1))
    assert fast.shape == ref.shape and fast.is_contiguous()
    assert torch.allclose(fast, ref, atol=1e-5)
    fast.sum().backward()
    g_fast = [p.grad.clone() for p in m.parameters()]
    m.zero_grad()
    ref.sum().backward()
    for a, b in zip(g_fast, [p.grad for p in m.parameters()], strict=True):
        assert torch.allclose(a, b, atol=1e-4)
