"""`gaudp-workbench train` on a real (small, synthetic) episode store; mismatches are one-line errors."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from gaudp.data import Episode, EpisodeStore, StoreSpec
from gaudp.errors import BadInputError, MismatchError
from gaudp.policy.checkpoint import load_policy


def _store(path, arms=2, T=12, h=32, w=40):
    cams = [f"head_camera_agent{i}" for i in range(arms)]
    spec = StoreSpec("LiftBarrier-rf", "fast", arms, {c: (h, w) for c in cams}, cams)
    store = EpisodeStore.create_or_open(path, spec)
    rng = np.random.default_rng(0)
    K = np.array([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]], np.float32)
    for seed in range(2):
        store.write_episode(
            Episode(
                seed=seed,
                success=True,
                rgb={c: rng.integers(0, 255, (T, h, w, 3), dtype=np.uint8) for c in cams},
                depth={c: rng.uniform(0.5, 1.5, (T, h, w)).astype(np.float32) for c in cams},
                K={c: np.repeat(K[None], T, 0) for c in cams},
                world_from_cam={c: np.repeat(np.eye(4, dtype=np.float32)[None], T, 0) for c in cams},
                qpos=rng.normal(size=(T, arms, 9)).astype(np.float32),
                state=rng.normal(size=(T, arms * 8)).astype(np.float32),
                action=rng.normal(size=(T, arms * 8)).astype(np.float32),
            )
        )
    return path


def _run(args):
    from workbench.cli import app

    return CliRunner().invoke(app, args)


def test_cli_train_dp_tiny(tmp_path):
    data = _store(tmp_path / "store")
    out = tmp_path / "run"
    res = _run(
        [
            "train",
            "--policy",
            "dp",
            "--task",
            "LiftBarrier-rf",
            "--data",
            str(data),
            "--preset",
            "tiny",
            "--steps",
            "3",
            "--device",
            "cpu",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert res.exit_code == 0, res.output
    assert "step 3" in res.output
    policy, meta = load_policy(out, task="LiftBarrier-rf", num_arms=2, kind="dp")
    assert meta["image_size"] == [32, 40] and meta["step"] == 3
    again = _run(["train", "--policy", "dp", "--task", "LiftBarrier-rf", "--data", str(data), "--preset", "tiny",
                  "--steps", "3", "--device", "cpu", "--out", str(out), "--no-progress"])
    assert again.exit_code == 0, again.output
    assert "already trained to step 3" in again.output


def test_cli_train_errors(tmp_path):
    data = _store(tmp_path / "store")
    res = _run(["train", "--policy", "dp", "--task", "StackCube-rf", "--data", str(data), "--preset", "tiny"])
    assert isinstance(res.exception, MismatchError) and "LiftBarrier-rf" in str(res.exception)
    res = _run(
        ["train", "--policy", "gaudp", "--task", "LiftBarrier-rf", "--data", str(data), "--preset", "tiny"]
    )
    assert isinstance(res.exception, BadInputError) and "--recon" in str(res.exception)
    res = _run(
        ["train", "--policy", "dp", "--ablation", "no_image", "--task", "LiftBarrier-rf", "--data", str(data)]
    )
    assert isinstance(res.exception, BadInputError) and "--ablation" in str(res.exception)
    base = ["train", "--policy", "dp", "--task", "LiftBarrier-rf", "--data", str(data), "--preset", "tiny"]
    for flag, value in (("--lr", "0"), ("--warmup-steps", "-1")):
        res = _run([*base, flag, value, "--out", str(tmp_path / "never")])
        assert isinstance(res.exception, BadInputError) and flag in str(res.exception)
    assert not (tmp_path / "never").exists()


def test_cli_train_lr_and_warmup_reach_the_run_config(tmp_path):
    import json

    data = _store(tmp_path / "store")
    out = tmp_path / "run"
    res = _run(["train", "--policy", "dp", "--task", "LiftBarrier-rf", "--data", str(data), "--preset", "tiny",
                "--steps", "2", "--lr", "3e-4", "--warmup-steps", "1", "--device", "cpu", "--out", str(out),
                "--no-progress"])
    assert res.exit_code == 0, res.output
    train_cfg = json.loads((out / "config.json").read_text())["train"]
    assert train_cfg["lr"] == 3e-4 and train_cfg["warmup_steps"] == 1


@pytest.mark.parametrize("arms", [2])
def test_cli_train_dp3_tiny(tmp_path, arms):
    data = _store(tmp_path / "store", arms)
    res = _run(
        [
            "train",
            "--policy",
            "dp3",
            "--task",
            "LiftBarrier-rf",
            "--data",
            str(data),
            "--preset",
            "tiny",
            "--steps",
            "2",
            "--device",
            "cpu",
            "--out",
            str(tmp_path / "run"),
            "--no-progress",
        ]
    )
    assert res.exit_code == 0, res.output


def test_cli_train_gaudp_with_real_reconstructor(tmp_path):
    from gaudp.config import preset
    from gaudp.recon.checkpoint import save_checkpoint
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel

    data = _store(tmp_path / "store")
    recon = save_checkpoint(tmp_path / "recon", ReconModel(preset(ReconConfig, "tiny")))
    out = tmp_path / "run"
    res = _run(
        [
            "train",
            "--policy",
            "gaudp",
            "--task",
            "LiftBarrier-rf",
            "--data",
            str(data),
            "--preset",
            "tiny",
            "--recon",
            str(recon),
            "--steps",
            "2",
            "--device",
            "cpu",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert res.exit_code == 0, res.output
    policy, meta = load_policy(out, kind="gaudp")
    assert meta["recon"]["path"].endswith("recon")
    assert policy.reconstructor is not None  # reloaded from the path the checkpoint records
