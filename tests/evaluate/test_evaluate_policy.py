"""Rendered closed loop with real (tiny, untrained) policies: the eval observation equals what training
reads from the store; one policy call per Ta steps with its chunk recorded; records written for replay;
GauDP's Gaussians and dispatched grids recorded; wrong checkpoints and training-seed overlap reported."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from gaudp.evaluate import (
    PolicySource,
    RolloutConfig,
    agent_cameras,
    policy_observation,
    policy_state,
    rollout,
)
from gaudp.evaluate.observation import policy_input_keys
from gaudp.policy import build_policy, make_policy_config
from gaudp.policy.checkpoint import make_meta, save_checkpoint
from gaudp.types import OBS_DEPTH, OBS_K, OBS_RGB, OBS_STATE, OBS_WORLD_FROM_CAM

TASK = "LiftBarrier-rf"


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def render_env():
    from gaudp.sim import make_env

    env = make_env(TASK, profile="fast", render=True)
    yield env
    env.close()


def save_tiny(
    path: Path,
    kind: str = "dp",
    task: str = TASK,
    num_arms: int = 2,
    extra: dict | None = None,
    recon=None,
    recon_meta=None,
) -> Path:
    torch.manual_seed(0)
    cfg = make_policy_config(kind, "tiny", num_arms)
    policy = build_policy(cfg, recon)
    if cfg.uses_gaussians:
        from gaudp.types import OBS_K as K_

        b = {
            OBS_RGB: torch.rand(2, cfg.n_obs_steps, num_arms, 3, *cfg.image_size),
            K_: torch.tensor([[30.0, 0, 20], [0, 30.0, 16], [0, 0, 1]]).expand(
                2, cfg.n_obs_steps, num_arms, 3, 3
            ),
            OBS_STATE: torch.rand(2, cfg.n_obs_steps, num_arms * 8),
            "action": torch.rand(2, cfg.horizon, num_arms * 8),
        }
        policy.fit_normalizer([b])
    else:
        g = torch.Generator().manual_seed(0)
        d = num_arms * 8
        policy.fit_normalizer(
            [],
            {
                OBS_STATE: torch.rand(64, d, generator=g) * 2 - 1,
                "action": torch.rand(64, d, generator=g) * 2 - 1,
            },
        )
    meta = make_meta(policy, task=task, step=1, recon=recon_meta, extra=extra)
    return save_checkpoint(path, policy, meta)


@pytest.mark.slow
def test_observation_matches_training_windows(render_env, tmp_path: Path) -> None:
    """A stored frame through WindowDataset == the same live frame through policy_observation, bit for bit."""
    from gaudp.data import EpisodeStore, WindowDataset
    from gaudp.experts.collect import run_expert, store_spec, to_episode
    from gaudp.sim import get_observation, make_env

    plan = make_env(TASK, render=False)
    run = run_expert(plan, 1000, save_states=False)
    plan.close()
    one = dataclasses.replace(run, actions=run.actions[:1], state=run.state[:1], qpos=run.qpos[:1], length=1)
    render_env.reset(seed=1000)
    stored = get_observation(render_env)
    store = EpisodeStore.create_or_open(tmp_path / "store", store_spec(TASK, "fast"))
    store.write_episode(to_episode(one, [stored], {}))

    cfg = make_policy_config("dp3", "tiny", 2)  # the kind that reads every key
    keys = policy_input_keys(cfg)
    ds = WindowDataset(
        tmp_path / "store", cfg.n_obs_steps, cfg.horizon, image_size=cfg.image_size, extra_keys=keys
    )
    item = ds[0]
    render_env.reset(seed=1000)  # a fresh live frame of the same seed
    live = get_observation(render_env)
    obs = policy_observation(
        live, policy_state(live["qpos"], np.ones(2)), agent_cameras(TASK), cfg.image_size, keys
    )
    for key in (OBS_RGB, OBS_STATE, OBS_K, OBS_DEPTH, OBS_WORLD_FROM_CAM):
        want = item[key][cfg.n_obs_steps - 1]
        assert obs[key].shape == (1, *want.shape), key
        assert obs[key].dtype == want.dtype, key
        assert torch.equal(obs[key][0], want), key
    assert obs[OBS_RGB].shape == (1, 2, 3, *cfg.image_size)


@pytest.mark.slow
def test_policy_rollout_calls_once_per_chunk(render_env, monkeypatch) -> None:
    torch.manual_seed(0)
    cfg = make_policy_config("dp", "tiny", 2)
    policy = build_policy(cfg)
    g = torch.Generator().manual_seed(0)
    policy.fit_normalizer(
        [],
        {
            OBS_STATE: torch.rand(64, 16, generator=g) * 2 - 1,
            "action": torch.rand(64, 16, generator=g) * 2 - 1,
        },
    )
    policy.eval()
    src = PolicySource(policy, agent_cameras(TASK))
    ta = cfg.n_action_steps
    rec = rollout(render_env, src, 1000, RolloutConfig(max_steps=2 * ta + 1, record_frames=True))
    calls = [s.step for s in rec.steps if s.predicted_chunk is not None]
    assert calls == [0, ta, 2 * ta] and rec.meta["policy_calls"] == 3
    for s in rec.steps:
        chunk_step = (s.step // ta) * ta
        chunk = rec.steps[chunk_step].predicted_chunk
        assert chunk.shape == (2, ta, 8)
        np.testing.assert_allclose(s.action, chunk[:, s.step - chunk_step], rtol=0, atol=1e-6)
        assert set(s.rgb) == set(rec.cameras) and s.qpos.shape == (2, 9)
    assert all(lat > 0 for lat in rec.meta["policy_latency_s"])
    # same seed, same actions (the sampler's generator is seeded per episode); unrecorded, only the agent
    # cameras are rendered, at the steps whose observation a prediction reads (To 3: 0, 4, 5, 6, 10, ...)
    import gaudp.sim

    rendered = []
    real = gaudp.sim.get_observation

    def counted(env, *args, **kwargs):
        obs = real(env, *args, **kwargs)
        rendered.append(sorted(obs["cameras"]))
        return obs

    monkeypatch.setattr(gaudp.sim, "get_observation", counted)
    rec2 = rollout(render_env, src, 1000, RolloutConfig(max_steps=2 * ta + 1, record_frames=False))
    assert len(rendered) == 2 * cfg.n_obs_steps + 1
    assert all(names == sorted(agent_cameras(TASK)) for names in rendered)
    assert len(set(agent_cameras(TASK))) < len(rec.cameras)  # the global camera was left out
    for a, b in zip(rec.steps, rec2.steps, strict=True):
        np.testing.assert_array_equal(a.action, b.action)


@pytest.mark.slow
def test_cli_policy_eval_records_and_overlap_warning(tmp_path: Path) -> None:
    from workbench.app.record_io import load_record
    from workbench.cli import app

    ckpt = save_tiny(tmp_path / "ckpt", extra={"train_seeds": [1000, 1001, 5]})
    res = CliRunner().invoke(
        app,
        [
            "eval",
            "--ckpt",
            str(ckpt),
            "--task",
            TASK,
            "--episodes",
            "1",
            "--max-steps",
            "7",
            "--out",
            str(tmp_path / "ev"),
            "--record",
            "all",
            "--no-progress",
            "--device",
            "cpu",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "overlap 1 training seeds" in res.output
    s = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert s["episodes"] == 1 and s["policy_calls"] == 2 and s["policy_calls_per_s"] > 0
    assert s["parameters"] > 1000 and s["policy_kind"] == "dp"
    row = json.loads((tmp_path / "ev" / "episodes.jsonl").read_text().splitlines()[0])
    # the episode's CPU seconds (the compute ledger's measure): at most every core this process may use
    assert 0 < row["cpu_s"] <= len(os.sched_getaffinity(0)) * row["wall_s"] + 0.05
    npz, rrd = (Path(p) for p in row["records"])
    assert rrd.suffix == ".rrd" and rrd.stat().st_size > 1000
    rec = load_record(npz)
    assert rec.num_steps == 7 and rec.steps[0].predicted_chunk.shape == (2, 6, 8)
    assert rec.meta["agent_base_poses"].shape == (2, 4, 4) and rec.steps[3].info["tcp_pos"].shape == (2, 3)


def test_wrong_checkpoint_is_one_line(tmp_path: Path) -> None:
    from workbench.cli import app

    other_task = save_tiny(tmp_path / "other", task="TwoRobotsStackCube-rf")
    three_arms = save_tiny(tmp_path / "three", num_arms=3)
    for ckpt, needle in ((other_task, "task 'TwoRobotsStackCube-rf'"), (three_arms, "arm count 3")):
        res = CliRunner().invoke(
            app, ["eval", "--ckpt", str(ckpt), "--task", TASK, "--out", str(tmp_path / "x"), "--no-progress"]
        )
        lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
        assert res.exit_code == 2 and len(lines) == 1 and needle in lines[0], res.output
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_gaudp_rollout_records_gaussians(render_env, tmp_path: Path) -> None:
    from gaudp.evaluate import rollout_record
    from gaudp.recon.checkpoint import save_checkpoint as save_recon
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel

    torch.manual_seed(0)
    recon = ReconModel(ReconConfig())
    rpath = save_recon(tmp_path / "recon.ckpt", recon)
    ckpt = save_tiny(tmp_path / "gaudp", kind="gaudp", recon=recon, recon_meta={"path": str(rpath)})
    rec = rollout_record(ckpt=str(ckpt), task=TASK, seed=1000, device="cpu", max_steps=2)
    s = rec.steps[0]
    assert rec.source == "policy:gaudp" and s.predicted_chunk is not None and s.policy_latency_s > 0
    assert s.gaussians["means"].shape == (2, 32, 40, 3) and s.gaussians_frame_world_from.shape == (4, 4)
    assert s.dispatched["agent1/colour"].shape == (32, 40, 3) and s.gaussians["opacities"].shape == (
        2,
        32,
        40,
    )
    assert rec.steps[1].gaussians is None


def test_eval_policy_runs_the_reconstructor_blocks_in_the_asked_dtype(tmp_path: Path) -> None:
    from gaudp.evaluate import load_eval_policy
    from gaudp.recon.checkpoint import save_checkpoint as save_recon
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel, native_bf16

    torch.manual_seed(0)
    recon = ReconModel(ReconConfig())
    rpath = save_recon(tmp_path / "recon.ckpt", recon)
    ckpt = save_tiny(tmp_path / "gaudp", kind="gaudp", recon=recon, recon_meta={"path": str(rpath)})
    dtypes = {}
    for name in ("float32", "bfloat16", "auto"):
        policy, _, _ = load_eval_policy(ckpt, TASK, "cpu", recon_dtype=name)
        r = policy.reconstructor
        dtypes[name] = r.trunk_dtype
        assert next(r.enc_blocks.parameters()).dtype == r.trunk_dtype
        assert r.head0.out.weight.dtype == torch.float32 and r.patch_embed.weight.dtype == torch.float32
    assert dtypes["float32"] == torch.float32 and dtypes["bfloat16"] == torch.bfloat16
    assert dtypes["auto"] == (torch.bfloat16 if native_bf16("cpu") else torch.float32)


def test_eval_identity_records_the_resolved_reconstructor_dtype() -> None:
    """An eval resumed with another reconstructor precision would mix episodes: recon_dtype is a resume key."""
    from gaudp.evaluate.eval import RESUME_KEYS, EvalConfig, _identity
    from gaudp.recon.model import native_bf16

    assert "recon_dtype" in RESUME_KEYS
    ids = {
        name: _identity(EvalConfig(recon_dtype=name, device="cpu"), "policy", None, "fast", uses_recon=True)
        for name in ("auto", "float32", "bfloat16")
    }
    assert ids["float32"]["recon_dtype"] == "float32" and ids["bfloat16"]["recon_dtype"] == "bfloat16"
    assert ids["auto"]["recon_dtype"] == ("bfloat16" if native_bf16("cpu") else "float32")
    assert (
        _identity(EvalConfig(device="cpu"), "policy", None, "fast")["recon_dtype"] is None
    )  # DP, DP3, no_gaussian


def test_step_cap_stops_episodes_at_a_multiple_of_the_longest_training_demo(tmp_path: Path) -> None:
    """--step-cap 2 over a store whose longest demo has 3 steps: every episode stops at step 6 (well inside
    LiftBarrier-rf's 500), results.json records the cap and what it was derived from, and a resume under
    another cap or beside --max-steps is refused."""
    from gaudp.errors import BadInputError, MismatchError
    from gaudp.evaluate.eval import EvalConfig, evaluate
    from tests.helpers.store import synthetic_store

    ckpt = save_tiny(tmp_path / "ckpt")
    store = synthetic_store(tmp_path / "store", T=3, episodes=2).path
    cfg = EvalConfig(task=TASK, episodes=1, record="none", device="cpu", step_cap=2)
    rep = evaluate(cfg, tmp_path / "ev", ckpt=ckpt, train_data=store, progress=False)
    s = rep.summary
    assert (s["step_cap"], s["longest_demo"], s["max_steps"]) == (2.0, 3, 6)
    row = json.loads((tmp_path / "ev" / "episodes.jsonl").read_text().splitlines()[0])
    assert row["steps"] == 6 and not row["success"]
    assert any("episodes stop at 6 steps" in n for n in rep.warnings)
    with pytest.raises(MismatchError, match="max_steps=6, this run has 9"):
        evaluate(dataclasses.replace(cfg, step_cap=3), tmp_path / "ev", ckpt=ckpt, train_data=store)
    with pytest.raises(MismatchError, match="step_cap=2.0, this run has 1.9"):  # the same 6 steps
        evaluate(dataclasses.replace(cfg, step_cap=1.9), tmp_path / "ev", ckpt=ckpt, train_data=store)
    with pytest.raises(BadInputError, match="not both"):
        evaluate(dataclasses.replace(cfg, max_steps=5), tmp_path / "ev2", ckpt=ckpt, train_data=store)
    with pytest.raises(BadInputError, match="longest demo >= 1"):
        EvalConfig(task=TASK, step_cap=0.5)
    with pytest.raises(BadInputError, match="--train-data .*nowhere"):
        evaluate(cfg, tmp_path / "ev3", ckpt=ckpt, train_data=tmp_path / "nowhere")
    other = synthetic_store(tmp_path / "other", task="TwoRobotsStackCube-rf", T=3, episodes=1).path
    with pytest.raises(BadInputError, match="a store of TwoRobotsStackCube-rf, not of LiftBarrier-rf"):
        evaluate(cfg, tmp_path / "ev4", ckpt=ckpt, train_data=other)
    assert not (tmp_path / "ev2").exists() and not (tmp_path / "ev3").exists()


def test_a_checkpoint_of_another_architecture_at_the_same_path_is_not_resumed_into(tmp_path: Path) -> None:
    """A run retrained under another recipe ends at the same step path: the eval begun on the old one is
    refused, by its parameter count, instead of mixing two policies' episodes."""
    import shutil

    from gaudp.errors import MismatchError
    from gaudp.evaluate.eval import EvalConfig, evaluate

    ckpt = save_tiny(tmp_path / "ckpt")
    cfg = EvalConfig(task=TASK, episodes=1, record="none", device="cpu", max_steps=2)
    evaluate(cfg, tmp_path / "ev", ckpt=ckpt, progress=False)
    first = json.loads((tmp_path / "ev" / "results.json").read_text())["parameters"]
    shutil.rmtree(ckpt)
    save_tiny(tmp_path / "ckpt", kind="dense2d")
    with pytest.raises(MismatchError, match=f"parameters={first}"):
        evaluate(dataclasses.replace(cfg, episodes=2), tmp_path / "ev", ckpt=ckpt, progress=False)
