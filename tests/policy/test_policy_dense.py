"""2-D and 3-D Dense Policy: coarse-to-fine expansion, real training, checkpoints, float16 export, bad configs."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import pytest
import torch
from safetensors.torch import load_file

from gaudp.config import preset
from gaudp.errors import BadInputError, MismatchError
from gaudp.policy import build_policy, make_policy_config
from gaudp.policy.checkpoint import load_policy
from gaudp.policy.config import DenseConfig
from gaudp.policy.dense import level_lengths, time_codes, upsample2x
from gaudp.policy.trainer import TrainConfig, train
from gaudp.types import OBS_DEPTH, OBS_K, OBS_RGB, OBS_STATE, OBS_WORLD_FROM_CAM
from tests.helpers.cli import invoke
from tests.helpers.policy import make_batch
from tests.helpers.store import smooth_store
from workbench.errors import error_line

DENSE = ("dense2d", "dense3d")


def _fitted(kind: str, seed: int = 0, **overrides):
    torch.manual_seed(seed)
    cfg = make_policy_config(kind, "tiny", 2, **overrides)
    policy = build_policy(cfg)
    batch = make_batch(cfg, 3, seed, depth=True)
    policy.fit_normalizer([batch])
    return policy.eval(), cfg, batch


@pytest.mark.parametrize("kind", DENSE)
def test_expansion_doubles_one_step_to_the_horizon(kind):
    policy, cfg, batch = _fitted(kind)
    assert cfg.head == "dense" and (cfg.horizon, cfg.n_obs_steps, cfg.n_action_steps) == (8, 3, 6)
    with torch.no_grad():
        state = policy._state(batch)
        levels = policy.head.expand(policy.encode(batch, state=state), state[:, -1])
    assert [tuple(x.shape) for x in levels] == [(3, n, cfg.dense.d_model) for n in (1, 2, 4, 8)]
    window = policy.predict_window(batch, torch.Generator().manual_seed(5))
    chunk = policy.predict_chunk(batch, torch.Generator().manual_seed(5))
    assert window.shape == (3, 8, 16) and chunk.shape == (3, 6, 16)
    assert torch.equal(chunk, window[:, 2:8])  # the Ta actions from the current step (To - 1)
    other = policy.predict_chunk(batch, torch.Generator().manual_seed(6))
    assert not torch.equal(chunk, other)  # the state masks come from the call's generator


def test_a_horizon_between_powers_of_two_grows_to_the_next_and_is_cropped():
    assert level_lengths(1) == [1] and level_lengths(8) == [1, 2, 4, 8] and level_lengths(5) == [1, 2, 4, 8]
    policy, cfg, batch = _fitted("dense2d", horizon=6, n_action_steps=4)
    assert policy.head.lengths == [1, 2, 4, 8]
    assert policy.predict_window(batch, torch.Generator().manual_seed(0)).shape == (3, 6, 16)
    assert policy.predict_chunk(batch, torch.Generator().manual_seed(0)).shape == (3, 4, 16)


def test_upsampling_keeps_cell_centres_and_the_last_level_sits_on_the_steps():
    x = torch.tensor([[[0.0], [1.0]]])  # (B 1, L 2, D 1)
    assert torch.allclose(upsample2x(x)[0, :, 0], torch.tensor([0.0, 0.25, 0.75, 1.0]))
    codes = time_codes(8, 8, 4)  # dims: sin(t), sin(t / 100), cos(t), cos(t / 100)
    assert torch.allclose(codes[:, 0], torch.sin(torch.arange(8.0)), atol=1e-6)
    assert torch.allclose(
        time_codes(1, 8, 4)[0, 0], torch.tensor(math.sin(3.5)), atol=1e-6
    )  # the window's middle


def test_refinement_is_bidirectional():
    """Every token attends to the later ones: changing only the last action token moves the first."""
    policy, cfg, _ = _fitted("dense2d")
    tokens = torch.randn(1, 4 + 2, cfg.dense.d_model)  # a length-4 level + the two conditioning tokens
    moved = tokens.clone()
    moved[0, 3] = torch.randn(cfg.dense.d_model)
    with torch.no_grad():
        a, b = policy.head.refiner(tokens), policy.head.refiner(moved)
    assert not torch.allclose(a[0, 0], b[0, 0])


def test_the_observation_and_the_state_both_move_the_actions():
    unmasked = dataclasses.replace(make_policy_config("dense3d", "tiny").dense, state_mask_ratio=0.0)
    policy, _, batch = _fitted("dense3d", dense=unmasked)
    g = torch.Generator
    base = policy.predict_window(batch, g().manual_seed(0))
    assert torch.equal(base, policy.predict_window(batch, g().manual_seed(1)))  # no mask: deterministic
    depth = {**batch, OBS_DEPTH: batch[OBS_DEPTH].flip(-1)}
    state = {**batch, OBS_STATE: batch[OBS_STATE] + 0.5}
    assert not torch.allclose(base, policy.predict_window(depth, g().manual_seed(0)))
    assert not torch.allclose(base, policy.predict_window(state, g().manual_seed(0)))


# -- training, checkpoints, export ------------------------------------------------------------------


def _store(tmp_path):
    path = tmp_path / "store"
    return path if path.exists() else smooth_store(path).path


@pytest.mark.slow  # 10-25 s each on the shared 2-core machine
@pytest.mark.parametrize("kind", DENSE)
def test_training_on_a_tiny_store_reduces_the_loss(tmp_path, kind):
    """The real trainer on a real store whose action windows follow from the state history."""
    from gaudp.data import EpisodeStore, WindowDataset

    cfg = make_policy_config(kind, "tiny", 2)
    store = EpisodeStore.open(_store(tmp_path))
    data = WindowDataset(
        store, cfg.n_obs_steps, cfg.horizon, image_size=cfg.image_size, extra_keys=cfg.variant.extra_keys
    )
    tcfg = dataclasses.replace(
        preset(TrainConfig, "tiny"), batch_size=8, steps=120, lr=2e-3, warmup_steps=10, ckpt_every=120
    )
    torch.manual_seed(0)
    res = train(
        build_policy(cfg), data, tcfg, tmp_path / "run", device="cpu", task="LiftBarrier-rf", progress=False
    )
    losses = [m["loss"] for m in res.metrics]
    assert len(losses) == 120 and all(math.isfinite(x) for x in losses)
    first, last = sum(losses[:10]) / 10, sum(losses[-10:]) / 10
    assert last < 0.6 * first, (first, last)
    meta = json.loads((res.checkpoint / "meta.json").read_text())
    assert meta["policy_kind"] == kind and meta["action_head"] == "dense" and meta["format_version"] == 3


class _Windows(torch.utils.data.Dataset):
    def __init__(self, cfg, n=8):
        batch = make_batch(cfg, n, 0, depth=cfg.uses_points)
        self.items = [{k: v[i] for k, v in batch.items()} for i in range(n)]

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


def _obs(cfg, seed=0):
    g = torch.Generator().manual_seed(seed)
    to, v, (h, w) = cfg.n_obs_steps, cfg.num_arms, cfg.image_size
    return {
        OBS_RGB: torch.rand(2, to, v, 3, h, w, generator=g),
        OBS_STATE: torch.randn(2, to, cfg.action_dim, generator=g),
        OBS_DEPTH: 0.6 + 0.4 * torch.rand(2, to, v, h, w, generator=g),
        OBS_K: torch.tensor([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]]).expand(2, to, v, 3, 3),
        OBS_WORLD_FROM_CAM: torch.eye(4).expand(2, to, v, 4, 4),
    }


@pytest.mark.parametrize("kind", DENSE)
def test_a_saved_dense_policy_reloads_to_identical_actions(tmp_path, kind):
    torch.manual_seed(0)
    cfg = make_policy_config(kind, "tiny", 2)
    policy = build_policy(cfg)
    tcfg = dataclasses.replace(preset(TrainConfig, "tiny"), steps=4, ckpt_every=4)
    res = train(
        policy, _Windows(cfg), tcfg, tmp_path / "run", device="cpu", task="LiftBarrier-rf", progress=False
    )
    loaded, meta = load_policy(tmp_path / "run", use_ema=False, task="LiftBarrier-rf", kind=kind)
    assert type(loaded) is type(policy) and meta["step"] == 4
    policy.eval()
    obs = _obs(cfg)
    a = policy.predict_window(obs, torch.Generator().manual_seed(3))
    b = loaded.predict_window(obs, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    # the head meta records must be the one the config builds
    meta_path = res.checkpoint / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "action_head": "diffusion"}))
    with pytest.raises(MismatchError, match="action head"):
        load_policy(tmp_path / "run")


def test_dense_training_resumes_exactly(tmp_path):
    """Dropout draws from the step's generator, so an interrupted run repeats the uninterrupted one."""
    cfg = make_policy_config("dense2d", "tiny", 2)
    tcfg = dataclasses.replace(preset(TrainConfig, "tiny"), steps=6, ckpt_every=3, keep_checkpoints=3)
    torch.manual_seed(0)
    full = train(build_policy(cfg), _Windows(cfg), tcfg, tmp_path / "a", seed=2, device="cpu", progress=False)
    b = tmp_path / "b"
    shutil.copytree(tmp_path / "a", b)
    shutil.rmtree(b / "checkpoints" / "step_00000006")
    (b / "checkpoints" / "latest.json").write_text(json.dumps({"dir": "step_00000003", "step": 3}))
    torch.manual_seed(99)  # another init and global RNG state: everything must come from the checkpoint
    resumed = train(build_policy(cfg), _Windows(cfg), tcfg, b, seed=2, device="cpu", progress=False)
    wa, wb = (
        load_file(full.checkpoint / "model.safetensors"),
        load_file(resumed.checkpoint / "model.safetensors"),
    )
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.parametrize("kind", DENSE)
def test_float16_export_predicts_like_the_float32_weights(tmp_path, monkeypatch, kind):
    monkeypatch.chdir(tmp_path)
    run, out = tmp_path / "run", tmp_path / "shipped"
    res = invoke(
        [
            "train",
            "--policy",
            kind,
            "--task",
            "LiftBarrier-rf",
            "--data",
            str(_store(tmp_path)),
            "--preset",
            "tiny",
            "--steps",
            "3",
            "--device",
            "cpu",
            "--out",
            str(run),
            "--no-progress",
        ]
    )
    assert res.exit_code == 0, res.output
    res = invoke(["export", str(run), "--out", str(out)])
    assert res.exit_code == 0, res.output
    halves = [k for k, v in load_file(out / "model.safetensors").items() if v.dtype == torch.float16]
    assert "head.obs_proj.weight" in halves  # the head's large tensors are rounded too (tiny: only that one)
    a, _ = load_policy(run)
    b, meta = load_policy(out)
    assert meta["exported"]["dtype"] == "float16" and meta["policy_kind"] == kind
    obs = _obs(a.cfg, 1)
    pa = a.predict_window(obs, torch.Generator().manual_seed(0))
    pb = b.predict_window(obs, torch.Generator().manual_seed(0))
    assert not torch.equal(pa, pb)  # rounded weights, not the same tensors
    assert (pa - pb).abs().max().item() <= 2e-2 * (pa.abs().max().item() + 1e-6)


# -- bad input --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad,field",
    [
        (dict(d_model=30, num_heads=4), "d_model"),
        (dict(num_layers=0), "num_layers"),
        (dict(ffn_dim=0), "ffn_dim"),
        (dict(dropout=1.0), "dropout"),
        (dict(state_mask_ratio=1.0), "state_mask_ratio"),
    ],
)
def test_bad_dense_configs_name_the_field(bad, field):
    with pytest.raises(BadInputError) as e:
        make_policy_config(
            "dense2d", "tiny", dense=DenseConfig(**{**dataclasses.asdict(DenseConfig()), **bad})
        )
    assert e.value.field == field and "\n" not in str(e.value)
    assert error_line(e.value).startswith(f"--{field.replace('_', '-')}: DenseConfig")


def test_denoising_options_are_refused_by_name():
    policy, cfg, batch = _fitted("dense2d")
    for kwargs, field in (
        (dict(num_inference_steps=10), "inference_steps"),
        (dict(sampler="ddim"), "sampler"),
        (dict(noise=torch.zeros(3, 8, 16)), "noise"),
    ):
        with pytest.raises(BadInputError) as e:
            policy.predict_window(batch, **kwargs)
        assert e.value.field == field


@pytest.mark.slow  # importing gaudp.evaluate loads the simulator stack (~5 s)
def test_evaluation_refuses_denoising_steps_for_a_dense_policy():
    from gaudp.evaluate.sources import PolicySource

    policy, _, _ = _fitted("dense2d")
    with pytest.raises(BadInputError) as e:
        PolicySource(policy, ["head_camera_agent0", "head_camera_agent1"], num_inference_steps=10)
    assert error_line(e.value).startswith("--inference-steps: dense2d expands its actions in one pass")


def test_a_run_saved_before_the_dense_config_existed_still_resumes(tmp_path):
    """A run config without the `dense` entry is the same DP run: it resumes; a real change is refused."""
    cfg = make_policy_config("dp", "tiny", 2)
    tcfg = dataclasses.replace(preset(TrainConfig, "tiny"), steps=2, ckpt_every=2)
    train(build_policy(cfg), _Windows(cfg), tcfg, tmp_path / "run", device="cpu", progress=False)
    path = tmp_path / "run" / "config.json"
    saved = json.loads(path.read_text())
    del saved["policy"]["dense"]
    path.write_text(json.dumps(saved))
    longer = dataclasses.replace(tcfg, steps=4)
    assert (
        train(build_policy(cfg), _Windows(cfg), longer, tmp_path / "run", device="cpu", progress=False).step
        == 4
    )
    saved["policy"]["resnet_width"] = 4
    path.write_text(json.dumps(saved))
    with pytest.raises(MismatchError, match="policy differs"):
        train(build_policy(cfg), _Windows(cfg), longer, tmp_path / "run", device="cpu", progress=False)
