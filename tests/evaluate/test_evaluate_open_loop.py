"""Open-loop action error on a store: training on the store must lower it, and bad flags are one line."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from typer.testing import CliRunner

from gaudp.config import preset
from gaudp.data import WindowDataset
from gaudp.errors import BadInputError
from gaudp.evaluate.open_loop import open_loop_error
from gaudp.policy import build_policy, make_policy_config
from gaudp.policy.trainer import TrainConfig, train
from gaudp.types import ACTION, OBS_STATE
from tests.helpers.store import smooth_store

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.slow  # ~20 s: a 150-step tiny training
def test_training_lowers_the_open_loop_error_and_the_cli_reports_it(tmp_path):
    from workbench.cli import app

    store = smooth_store(tmp_path / "store", episodes=3)
    cfg = make_policy_config("dense2d", "tiny", 2)  # one expansion per window: quick and deterministic
    data = WindowDataset(
        store, cfg.n_obs_steps, cfg.horizon, image_size=cfg.image_size, extra_keys=cfg.variant.extra_keys
    )
    torch.manual_seed(0)
    untrained = build_policy(cfg)
    untrained.fit_normalizer([], {OBS_STATE: data.all_of(OBS_STATE), ACTION: data.all_of(ACTION)})
    before = open_loop_error(untrained, store, every=2)
    tcfg = dataclasses.replace(
        preset(TrainConfig, "tiny"), batch_size=8, steps=150, lr=2e-3, warmup_steps=10, ckpt_every=150
    )
    torch.manual_seed(0)
    train(
        build_policy(cfg), data, tcfg, tmp_path / "run", device="cpu", task="LiftBarrier-rf", progress=False
    )

    out = tmp_path / "open_loop.json"
    res = CliRunner().invoke(
        app,
        [
            "open-loop",
            "--ckpt",
            str(tmp_path / "run"),
            "--data",
            str(store.path),
            "--every",
            "2",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    after = json.loads(out.read_text())
    assert after["windows"] == before.windows > 10 and after["episodes"] == [0, 1, 2]
    assert after["joint_rad"] < 0.5 * before.joint_rad, (before.joint_rad, after["joint_rad"])
    assert len(after["joint_rad_per_arm"]) == 2 and f"{after['joint_rad']:.4f}" in res.output

    one = open_loop_error(untrained, store, episodes=[1], every=2)
    assert one.episodes == [1] and 0 < one.windows < before.windows
    bad = CliRunner().invoke(
        app, ["open-loop", "--ckpt", str(tmp_path / "run"), "--data", str(store.path), "--episode", "7"]
    )
    assert bad.exit_code != 0 and "--episode" in bad.output and "episodes 0..2" in bad.output
    with pytest.raises(BadInputError, match="no denoising steps"):
        open_loop_error(untrained, store, inference_steps=10)
    other = smooth_store(tmp_path / "other", task="PlaceFood-rf", episodes=1)  # same arm count, other task
    wrong = CliRunner().invoke(app, ["open-loop", "--ckpt", str(tmp_path / "run"), "--data", str(other.path)])
    assert wrong.exit_code != 0 and "PlaceFood-rf" in wrong.output
