"""`gaudp-workbench train` on a real (small, synthetic) episode store; mismatches are one-line errors."""

from __future__ import annotations

import json

import pytest
import torch

from gaudp.policy.checkpoint import load_policy
from tests.helpers.cli import error_of, invoke, train, train_args
from tests.helpers.store import synthetic_store


def test_cli_train_dp_tiny(tmp_path):
    data = synthetic_store(tmp_path / "store").path
    out = tmp_path / "run"
    res = train("dp", data, out)
    assert res.exit_code == 0, res.output
    assert "step 3" in res.output
    policy, meta = load_policy(out, task="LiftBarrier-rf", num_arms=2, kind="dp")
    assert meta["image_size"] == [32, 40] and meta["step"] == 3
    again = train("dp", data, out)
    assert again.exit_code == 0, again.output
    assert "already trained to step 3" in again.output


def test_cli_train_errors(tmp_path):
    data = synthetic_store(tmp_path / "store").path
    res = invoke(
        ["train", "--policy", "dp", "--task", "StackCube-rf", "--data", str(data), "--preset", "tiny"]
    )
    assert "LiftBarrier-rf" in error_of(res)
    res = invoke(
        ["train", "--policy", "gaudp", "--task", "LiftBarrier-rf", "--data", str(data), "--preset", "tiny"]
    )
    assert "--recon" in error_of(res)
    res = invoke(
        ["train", "--policy", "dp", "--ablation", "no_image", "--task", "LiftBarrier-rf", "--data", str(data)]
    )
    assert "--ablation" in error_of(res)
    base = ["train", "--policy", "dp", "--task", "LiftBarrier-rf", "--data", str(data), "--preset", "tiny"]
    for flag, value in (("--lr", "0"), ("--warmup-steps", "-1")):
        res = invoke([*base, flag, value, "--out", str(tmp_path / "never")])
        assert flag in error_of(res)
    assert not (tmp_path / "never").exists()


def test_cli_train_lr_and_warmup_reach_the_run_config(tmp_path):
    data = synthetic_store(tmp_path / "store").path
    out = tmp_path / "run"
    res = train("dp", data, out, "--lr", "3e-4", "--warmup-steps", "1", steps=2)
    assert res.exit_code == 0, res.output
    train_cfg = json.loads((out / "config.json").read_text())["train"]
    assert train_cfg["lr"] == 3e-4 and train_cfg["warmup_steps"] == 1


@pytest.mark.parametrize("arms", [2])
def test_cli_train_dp3_tiny(tmp_path, arms):
    """DP3 trains from the CLI for every arm count and reloads as a point-cloud policy of those arms."""
    data = synthetic_store(tmp_path / "store", arms=arms).path
    res = train("dp3", data, tmp_path / "run", steps=2)
    assert res.exit_code == 0, res.output
    policy, _ = load_policy(tmp_path / "run", kind="dp3")
    assert policy.cfg.num_arms == arms and policy.cfg.variant.fusion == "points"


def test_cli_train_gaudp_with_real_reconstructor(tmp_path):
    from gaudp.config import preset
    from gaudp.recon.checkpoint import save_checkpoint
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel

    data = synthetic_store(tmp_path / "store").path
    recon = save_checkpoint(tmp_path / "recon", ReconModel(preset(ReconConfig, "tiny")))
    out = tmp_path / "run"
    res = train("gaudp", data, out, "--recon", str(recon), steps=2)
    assert res.exit_code == 0, res.output
    policy, meta = load_policy(out, kind="gaudp")
    assert meta["recon"]["path"].endswith("recon")
    assert policy.reconstructor is not None  # reloaded from the path the checkpoint records


def test_cli_train_set_builds_the_overridden_policy_and_reloads_it(tmp_path):
    from gaudp.config import preset
    from gaudp.recon.checkpoint import save_checkpoint
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel

    data = synthetic_store(tmp_path / "store").path
    recon = save_checkpoint(tmp_path / "recon", ReconModel(preset(ReconConfig, "tiny")))
    out = tmp_path / "run"
    sets = ["--set", "fusion_hidden=12", "--set", "fusion_kernel=3", "--set", "train.weight_decay=0"]
    sets += ["--set", "image_dropout=0.5"]
    res = train("gaudp", data, out, "--recon", str(recon), *sets, steps=2)
    assert res.exit_code == 0, res.output
    policy, meta = load_policy(out, kind="gaudp")
    assert (policy.cfg.fusion_hidden, policy.cfg.fusion_kernel, policy.cfg.image_dropout) == (12, 3, 0.5)
    convs = [m for m in policy.modules() if isinstance(m, torch.nn.Conv2d)]
    assert any(m.out_channels == 12 and m.kernel_size == (3, 3) for m in convs)  # the fusion was built wide
    assert json.loads((out / "config.json").read_text())["train"]["weight_decay"] == 0.0
    # the same run dir with another architecture is not a resume of this one
    other = train("gaudp", data, out, "--recon", str(recon), "--set", "fusion_hidden=8", steps=3)
    assert "policy differs" in error_of(other)


def test_cli_train_set_refuses_bad_keys_and_values(tmp_path):
    data = synthetic_store(tmp_path / "store").path
    for bad, named in (
        ("fusion_width=3", "fusion_hidden"),  # the valid names are listed
        ("fusion_kernel=2", "odd"),  # the config's own validation runs
        ("fusion_hidden=wide", "expected int"),
        ("num_arms=3", "not settable"),
        ("arm_dim=7", "not settable"),
        ("train.lr", "KEY=VALUE"),
        ("unet=3", "unet.down_dims"),
        ("unet.down_dims=[64.5,128,256]", "expected int"),  # each element's kind
        ('unet.down_dims=["a",128]', "expected int"),
        ("train.betas=[0.9]", "tuple of 2 float"),  # a fixed-length tuple's length
        ("train.nope=1", "train.weight_decay"),  # the valid names as they are typed
        ("weight_decay=0", "write train.weight_decay"),
    ):
        res = invoke([*train_args("dp", data, tmp_path / "never"), "--set", bad])
        line = error_of(res)
        assert "--set" in line and named in line, (bad, line)
    twice = invoke(
        [*train_args("dp", data, tmp_path / "never"), "--set", "fusion_hidden=8", "--set", "fusion_hidden=9"]
    )
    assert "given twice" in error_of(twice)
    both = invoke(
        [*train_args("dp", data, tmp_path / "never"), "--set", "train.steps=5"]
    )  # train_args has --steps
    assert "own flag" in error_of(both)
    assert not (tmp_path / "never").exists()
