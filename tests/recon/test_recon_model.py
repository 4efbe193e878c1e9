"""Reconstructor model: shapes, the view-0 frame convention, parameter ranges, bad input, checkpoints."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from gaudp.config import preset
from gaudp.errors import BadInputError, MismatchError
from gaudp.recon.checkpoint import load_checkpoint, save_checkpoint
from gaudp.recon.config import ReconConfig
from gaudp.recon.model import ReconModel, native_bf16, reconstruct, resolve_trunk_dtype


def _inputs(cfg: ReconConfig, B: int = 2, V: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(B, V, 3, cfg.image_height, cfg.image_width, generator=g)
    K = torch.tensor([[30.0, 0, cfg.image_width / 2 + 1.5], [0, 28.0, cfg.image_height / 2 - 2.0], [0, 0, 1]])
    K = K.expand(B, V, 3, 3).clone()
    K[:, 1:, 0, 0] = 35.0
    return images, K


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return ReconModel(preset(ReconConfig, "tiny"))


@pytest.mark.parametrize("V", [2, 3, 4])
def test_output_shapes_and_ranges(tiny_model, V):
    cfg = tiny_model.cfg
    images, K = _inputs(cfg, V=V)
    g = reconstruct(tiny_model, images, K)
    H, W = cfg.image_height, cfg.image_width
    assert g.frame == "cam0"
    assert g.batch_shape == (2, V, H, W)
    assert g.means.shape == (2, V, H, W, 3) and g.quats.shape == (2, V, H, W, 4)
    assert torch.allclose(g.quats.norm(dim=-1), torch.ones(2, V, H, W), atol=1e-5)
    assert ((g.opacities > 0) & (g.opacities < 1)).all()
    assert ((g.colors >= 0) & (g.colors <= 1)).all()
    assert (g.scales >= cfg.min_scale).all() and (g.scales <= cfg.max_scale).all()
    poses = g.meta["cam0_from_cam"]
    assert poses.shape == (2, V, 4, 4)
    assert torch.allclose(poses[:, 0], torch.eye(4).expand(2, 4, 4))
    R = poses[..., :3, :3]
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3).expand(2, V, 3, 3), atol=1e-5)
    assert g.view_grid(1).batch_shape == (2, H, W)


def test_view0_gaussians_project_back_onto_their_pixel(tiny_model):
    cfg = tiny_model.cfg
    images, K = _inputs(cfg, V=2)
    with torch.no_grad():  # perturb the depth head so depths vary per pixel
        tiny_model.head0.out.weight.normal_(std=0.3)
    g = reconstruct(tiny_model, images, K)
    m = g.means[:, 0]  # (B, H, W, 3) in view 0's camera frame
    assert (m[..., 2] > 0).all()
    depth = m[..., 2]
    assert depth.std() > 1e-3  # not a constant plane: the check below is not trivially true
    uv = (K[:, 0, None, None] @ (m / m[..., 2:]).unsqueeze(-1)).squeeze(-1)[..., :2]
    v, u = torch.meshgrid(
        torch.arange(cfg.image_height) + 0.5, torch.arange(cfg.image_width) + 0.5, indexing="ij"
    )
    assert torch.allclose(uv[..., 0], u.expand_as(uv[..., 0]), atol=1e-3)
    assert torch.allclose(uv[..., 1], v.expand_as(uv[..., 1]), atol=1e-3)


def test_xyz_mode_runs():
    cfg = dataclasses.replace(preset(ReconConfig, "tiny"), other_views="xyz")
    model = ReconModel(cfg)
    g = reconstruct(model, *_inputs(cfg, V=2))
    assert torch.isfinite(g.means).all()
    assert g.means[:, 1, ..., 2].mean() > 0  # starts in front of view 0 (init depth)


def test_bad_inputs_are_clear_errors(tiny_model):
    cfg = tiny_model.cfg
    images, K = _inputs(cfg, V=3)
    with pytest.raises(BadInputError, match="built for 32x40"):
        reconstruct(tiny_model, images[..., :16, :], K)
    with pytest.raises(BadInputError, match="2..4 views, got 1"):
        reconstruct(tiny_model, images[:, :1], K[:, :1])
    many, manyK = _inputs(cfg, V=5)
    with pytest.raises(BadInputError, match="got 5"):
        reconstruct(tiny_model, many, manyK)
    with pytest.raises(BadInputError, match="K: expected"):
        reconstruct(tiny_model, images, K[:, :2])
    with pytest.raises(BadInputError, match="uint8"):
        reconstruct(tiny_model, (images * 255).byte(), K)
    with pytest.raises(BadInputError, match=r"\(B, V, 3, H, W\)"):
        reconstruct(tiny_model, images[0], K)


def test_config_validation():
    with pytest.raises(BadInputError, match="multiple of patch_size"):
        ReconConfig(image_height=30)
    with pytest.raises(BadInputError, match="other_views"):
        ReconConfig(other_views="free")


def test_checkpoint_round_trip(tmp_path, tiny_model):
    cfg = tiny_model.cfg
    images, K = _inputs(cfg, V=2, seed=3)
    path = save_checkpoint(tmp_path / "a.ckpt", tiny_model, {"note": "x"})
    loaded = load_checkpoint(path)
    assert loaded.model.cfg == cfg and loaded.meta["note"] == "x"
    a, b = reconstruct(tiny_model, images, K), reconstruct(loaded.model, images, K)
    for name in ("means", "quats", "scales", "opacities", "colors"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    save_checkpoint(path, tiny_model, {"note": "y"})  # replacing in place works
    assert load_checkpoint(path).meta["note"] == "y"


def test_checkpoint_of_another_model_is_refused(tmp_path, tiny_model):
    path = save_checkpoint(tmp_path / "a.ckpt", tiny_model)
    other = tmp_path / "other.ckpt"
    other.mkdir()
    (other / "config.json").write_text('{"kind": "gaudp.policy.diffusion"}')
    with pytest.raises(MismatchError, match="gaudp.policy.diffusion"):
        load_checkpoint(other)
    with pytest.raises(MismatchError, match="not a reconstructor checkpoint"):
        load_checkpoint(tmp_path)
    # weights of a differently sized model under this config
    big = ReconModel(dataclasses.replace(tiny_model.cfg, enc_dim=32, enc_heads=2))
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in big.state_dict().items()}, str(path / "model.safetensors"))
    with pytest.raises(MismatchError, match="do not match its config"):
        load_checkpoint(path)


def test_soft_scale_cap_bounds_scales_and_keeps_their_gradient():
    torch.manual_seed(0)
    cfg = dataclasses.replace(preset(ReconConfig, "tiny"), max_scale=0.02)
    soft, hard = ReconModel(cfg), ReconModel(dataclasses.replace(cfg, scale_cap="clamp"))
    hard.load_state_dict(soft.state_dict())
    for m in (soft, hard):  # push every raw scale far past the cap (channels: depth, opacity, 3 scales, ...)
        m.head0.out.bias.data[2:5] += 50.0
        m.head1.out.bias.data[2:5] += 50.0
    images, K = _inputs(cfg, V=2)
    grads = {}
    for name, m in (("soft", soft), ("clamp", hard)):
        g = m(images, K)
        assert float(g.scales.detach().max()) <= cfg.max_scale + 1e-7
        g.scales.sum().backward()
        grads[name] = m.head0.out.bias.grad[2:5].abs().sum().item()
    assert grads["clamp"] == 0.0  # the trap: a clamped scale never learns to shrink
    assert grads["soft"] > 0.0


def test_checkpoints_without_scale_cap_load_with_the_hard_clamp(tmp_path, tiny_model):
    import json

    path = save_checkpoint(tmp_path / "old.ckpt", tiny_model)
    meta = json.loads((path / "config.json").read_text())
    meta["model"].pop("scale_cap")
    (path / "config.json").write_text(json.dumps(meta))
    assert load_checkpoint(path).model.cfg.scale_cap == "clamp"
    assert ReconConfig().scale_cap == "soft"
    with pytest.raises(BadInputError, match="scale_cap"):
        ReconConfig(scale_cap="tanh")


def test_rope_is_a_relative_rotation_per_axis():
    """RoPE-2D: norms are kept, and q.k after rotation depends only on the (row, col) offset, per axis."""
    from gaudp.recon.model import apply_rope, rope_tables

    d = 16
    pos = torch.tensor([[0, 0], [2, 5], [3, 1], [5, 6]])  # (row, col) of four tokens
    cos, sin = rope_tables(pos, d, 100.0)
    g = torch.Generator().manual_seed(0)
    q, k = torch.randn(1, 1, 1, d, generator=g), torch.randn(1, 1, 1, d, generator=g)

    def rot(x, i):
        return apply_rope(x, cos[i : i + 1], sin[i : i + 1])

    assert torch.allclose(rot(q, 1).norm(), q.norm(), atol=1e-5)
    assert torch.allclose(rot(q, 0), q)  # position (0, 0) is the identity
    # offsets (3, 1) -> (5, 6) and (0, 0) -> (2, 5) are both (+2, +5): the same score
    s1 = (rot(q, 3) * rot(k, 2)).sum()
    s2 = (rot(q, 1) * rot(k, 0)).sum()
    assert torch.allclose(s1, s2, atol=1e-5), (float(s1), float(s2))
    # and a different offset gives a different score
    assert not torch.allclose((rot(q, 2) * rot(k, 0)).sum(), s2, atol=1e-3)


def test_bfloat16_trunk_keeps_float32_outputs_close_to_float32():
    """Inference precision (set_trunk_dtype): only the transformer blocks change dtype; the Gaussians stay
    float32 and near the float32 model's (bf16 keeps ~3 significant digits per activation)."""
    import copy

    torch.manual_seed(0)
    model = ReconModel(preset(ReconConfig, "tiny")).eval()
    images, K = _inputs(model.cfg, V=3)
    ref = reconstruct(model, images, K)
    low = copy.deepcopy(model).set_trunk_dtype(torch.bfloat16)
    assert next(low.dec_blocks2.parameters()).dtype == torch.bfloat16
    assert low.head1.out.weight.dtype == torch.float32 and low.decoder_embed.weight.dtype == torch.float32
    g = reconstruct(low, images, K)
    for name in ("means", "scales", "opacities", "colors", "quats"):
        a, b = getattr(g, name), getattr(ref, name)
        assert a.dtype == torch.float32
        assert not torch.equal(a, b)  # the blocks really ran in bf16
        rel = (a - b).abs().median() / b.abs().median().clamp_min(1e-6)
        assert rel < 2e-2, name
    back = low.set_trunk_dtype(torch.float32)
    assert torch.allclose(reconstruct(back, images, K).means, ref.means, atol=5e-2)
    with pytest.raises(BadInputError, match="set_trunk_dtype"):
        model.set_trunk_dtype(torch.float16)


def test_resolve_trunk_dtype_names_the_flag():
    assert resolve_trunk_dtype("float32", "cpu") == torch.float32
    assert resolve_trunk_dtype("bfloat16", "cpu") == torch.bfloat16
    assert resolve_trunk_dtype("auto", "cpu") == (torch.bfloat16 if native_bf16("cpu") else torch.float32)
    with pytest.raises(BadInputError, match="^recon_dtype: "):
        resolve_trunk_dtype("fp8", "cpu")
