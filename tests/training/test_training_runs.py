"""The shared run pieces on their own: metrics log truncation, the latest marker, the NaN/Inf stop, devices,
and the config fields' two spellings."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest
import torch

from gaudp.config import from_dict, to_dict
from gaudp.errors import BadInputError, CorruptArtifactError, GaudpError
from gaudp.training import (
    POLICY_STEPS,
    RECON_STEPS,
    MetricsLog,
    StepCheckpoints,
    TrainingDivergedError,
    check_finite_loss,
    resolve_device,
)

ROOT = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------------------------------------ metrics
def _lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


def test_resume_drops_a_torn_last_line_and_steps_past_the_checkpoint(tmp_path):
    path = tmp_path / "metrics.jsonl"
    log = MetricsLog(path)
    for s in range(1, 6):
        log.append({"step": s, "loss": 1.0 / s})
    with open(path, "a") as f:
        f.write('{"step": 6, "loss": 0.1')  # killed mid-append: no closing brace, no newline
    log.resume_at(4)
    assert [r["step"] for r in _lines(path)] == [1, 2, 3, 4]
    log.append({"step": 5, "loss": 0.2})  # the resumed run follows on
    assert [r["step"] for r in _lines(path)] == [1, 2, 3, 4, 5]


def test_resume_past_the_end_keeps_every_complete_line(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"step": 1}\n\n{"step": 2}\n{"st')
    MetricsLog(path).resume_at(10)
    assert path.read_text() == '{"step": 1}\n{"step": 2}\n'


def test_a_complete_last_line_without_newline_is_kept_and_terminated(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"step": 1}\n{"step": 2}')
    log = MetricsLog(path)
    log.resume_at(2)
    log.append({"step": 3})
    assert [r["step"] for r in _lines(path)] == [1, 2, 3]


def test_resume_at_zero_empties_the_log_and_a_missing_log_stays_missing(tmp_path):
    path = tmp_path / "metrics.jsonl"
    MetricsLog(path).resume_at(0)
    assert not path.exists()
    path.write_text('{"step": 1}\n{"step": 2}\n')
    MetricsLog(path).resume_at(0)
    assert path.read_text() == ""


# ------------------------------------------------------------------------------------------ latest marker
def _fake_checkpoint(path: Path) -> None:
    """A stand-in for a loop's own atomic checkpoint writer."""
    path.mkdir(parents=True)
    (path / "weights").write_text(path.name)


def test_policy_layout_is_checkpoints_step_dirs_and_a_json_marker(tmp_path):
    steps = StepCheckpoints(tmp_path, POLICY_STEPS)
    assert steps.latest() is None
    path = steps.save(4, _fake_checkpoint, keep=2)
    assert path == tmp_path / "checkpoints" / "step_00000004"
    assert json.loads((tmp_path / "checkpoints" / "latest.json").read_text()) == {
        "dir": "step_00000004",
        "step": 4,
    }
    assert steps.latest() == path


def test_recon_layout_is_step_ckpt_dirs_in_the_run_dir_and_a_text_marker(tmp_path):
    steps = StepCheckpoints(tmp_path, RECON_STEPS)
    path = steps.save(2, _fake_checkpoint, keep=2)
    assert path == tmp_path / "step_0000002.ckpt"
    assert (tmp_path / "latest").read_text() == "step_0000002.ckpt\n"
    assert steps.latest() == path


def test_markers_written_by_hand_in_either_format_are_found(tmp_path):
    pol = tmp_path / "pol" / "checkpoints"
    _fake_checkpoint(pol / "step_00000012")
    (pol / "latest.json").write_text(json.dumps({"dir": "step_00000012", "step": 12}))  # compact, unsorted
    assert StepCheckpoints(tmp_path / "pol", POLICY_STEPS).latest() == pol / "step_00000012"
    rec = tmp_path / "rec"
    _fake_checkpoint(rec / "step_0000030.ckpt")
    (rec / "latest").write_text("step_0000030.ckpt")  # no trailing newline
    assert StepCheckpoints(rec, RECON_STEPS).latest() == rec / "step_0000030.ckpt"


@pytest.mark.parametrize(
    "layout, text",
    [
        (POLICY_STEPS, "[]"),
        (POLICY_STEPS, '{"dir": "step_'),
        (RECON_STEPS, ""),
        (RECON_STEPS, "../elsewhere\n"),
    ],
)
def test_an_unreadable_marker_is_one_corrupt_artifact_line(tmp_path, layout, text):
    steps = StepCheckpoints(tmp_path, layout)
    steps.root.mkdir(parents=True, exist_ok=True)
    steps.marker.write_text(text)
    with pytest.raises(CorruptArtifactError, match=layout.marker) as e:
        steps.latest()
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("layout", [POLICY_STEPS, RECON_STEPS])
def test_a_marker_swap_that_fails_leaves_the_previous_latest(tmp_path, monkeypatch, layout):
    steps = StepCheckpoints(tmp_path, layout)
    first = steps.save(2, _fake_checkpoint, keep=3)
    before = steps.marker.read_bytes()

    def full_disk(*a, **k):
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(os, "replace", full_disk)  # the rename that publishes the new marker
        with pytest.raises(OSError):
            steps.save(4, _fake_checkpoint, keep=3)
    assert steps.marker.read_bytes() == before and steps.latest() == first
    assert not [
        p.name for p in steps.root.iterdir() if p.name.startswith(f".{layout.marker}")
    ]  # no temp left


def test_a_checkpoint_write_that_fails_is_never_marked(tmp_path):
    steps = StepCheckpoints(tmp_path, RECON_STEPS)
    first = steps.save(2, _fake_checkpoint, keep=2)

    def killed(path):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        steps.save(4, killed, keep=2)
    assert steps.latest() == first


def test_prune_keeps_the_latest_and_the_newest_others(tmp_path):
    steps = StepCheckpoints(tmp_path, RECON_STEPS)
    for s in (1, 2, 3, 4):
        steps.save(s, _fake_checkpoint, keep=10)
    (tmp_path / "final.ckpt").mkdir()  # not a step checkpoint: never pruned
    steps.prune(2)
    assert sorted(p.name for p in tmp_path.glob("*.ckpt")) == [
        "final.ckpt",
        "step_0000003.ckpt",
        "step_0000004.ckpt",
    ]
    steps.prune(1)
    assert sorted(p.name for p in tmp_path.glob("*.ckpt")) == ["final.ckpt", "step_0000004.ckpt"]


def test_prune_never_deletes_an_older_latest(tmp_path):
    steps = StepCheckpoints(tmp_path, POLICY_STEPS)
    for s in (4, 8, 12):
        steps.save(s, _fake_checkpoint, keep=10)
    (steps.marker).write_text(json.dumps({"dir": "step_00000004", "step": 4}))
    steps.prune(2)
    assert sorted(p.name for p in steps.root.glob("step_*")) == ["step_00000004", "step_00000012"]


# --------------------------------------------------------------------------------------- NaN / Inf stop
def test_non_finite_loss_names_the_step_and_the_intact_checkpoint(tmp_path):
    good = tmp_path / "checkpoints" / "step_00000004"
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(TrainingDivergedError) as e:
            check_finite_loss(bad, step=5, run_dir=tmp_path, last_good=good)
        msg = str(e.value)
        assert "at step 5" in msg and f"the last good checkpoint {good} is intact" in msg and "\n" not in msg
        assert isinstance(e.value, GaudpError)  # the CLI prints it as one error line
    with pytest.raises(TrainingDivergedError, match="at step 1; .*no checkpoint was saved yet"):
        check_finite_loss(float("nan"), step=1, run_dir=tmp_path, last_good=None)
    check_finite_loss(0.25, step=3, run_dir=tmp_path, last_good=None)


def test_diverged_error_is_the_one_the_policy_package_exports():
    from gaudp.policy import TrainingDivergedError as from_policy
    from gaudp.policy.trainer import TrainingDivergedError as from_trainer

    assert from_policy is TrainingDivergedError is from_trainer


# ---------------------------------------------------------------------------------------------- devices
def test_resolve_device():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(BadInputError, match="expected auto, cpu, cuda or cuda:N") as e:
        resolve_device("gpu0")
    assert e.value.field == "device"
    if not torch.cuda.is_available():
        with pytest.raises(BadInputError, match="no CUDA device is visible"):
            resolve_device("cuda")


def test_every_loop_resolves_devices_with_the_one_function():
    import gaudp.policy.trainer as pt
    import gaudp.recon.slim as rs
    import gaudp.recon.train as rt

    assert pt.resolve_device is rt.resolve_device is rs.resolve_device is resolve_device


# --------------------------------------------------------------------------------- config field spellings
def test_policy_train_config_reads_its_saved_spelling():
    from gaudp.policy.trainer import TrainConfig, load_train_config

    saved = {
        "batch_size": 32,
        "betas": [0.95, 0.999],
        "cache_derived_inputs": True,
        "checkpoint_every": 500,
        "ema_max": 0.9999,
        "ema_power": 0.75,
        "epochs": 100,
        "eps": 1e-08,
        "grad_clip_norm": 0.0,
        "keep_checkpoints": 2,
        "lr": 0.001,
        "max_steps": 8000,
        "normalizer_batches": 4,
        "num_workers": 0,
        "warmup_steps": 300,
        "weight_decay": 1e-06,
    }  # a cpu-preset run's config.json "train"
    cfg = load_train_config(saved)
    assert cfg == TrainConfig(steps=8000, ckpt_every=500, lr=1e-3, warmup_steps=300)
    written = to_dict(cfg)
    assert written["steps"] == 8000 and written["ckpt_every"] == 500
    assert "max_steps" not in written and "checkpoint_every" not in written
    assert TrainConfig(max_steps=3, checkpoint_every=2) == TrainConfig(steps=3, ckpt_every=2)
    assert dataclasses.replace(cfg, max_steps=4).steps == 4  # keywords too (replace passes `steps` as well)
    with pytest.raises(BadInputError, match="unknown config keys"):
        load_train_config({**saved, "max_stepz": 1})


def test_recon_train_config_reads_the_shipped_checkpoints_spelling():
    from gaudp.recon.train import TrainConfig

    shipped = json.loads((ROOT / "checkpoints" / "recon_slim_cpu" / "config.json").read_text())["train"]
    assert "grad_clip" in shipped and "grad_clip_norm" not in shipped
    cfg = from_dict(TrainConfig, shipped)
    assert cfg.grad_clip_norm == shipped["grad_clip"] and cfg.ckpt_every == shipped["ckpt_every"]
    assert from_dict(TrainConfig, to_dict(cfg)) == cfg
    assert TrainConfig(grad_clip=0.25).grad_clip_norm == 0.25


def test_bad_values_name_their_field():
    from gaudp.policy.trainer import TrainConfig

    for kw, field in (
        ({"ckpt_every": 0}, "ckpt_every"),
        ({"batch_size": 0}, "batch_size"),
        ({"lr": 0.0}, "lr"),
        ({"steps": 0, "epochs": 0}, "steps"),
    ):
        with pytest.raises(BadInputError) as e:
            TrainConfig(**kw)
        assert e.value.field == field and "\n" not in str(e.value)


# ------------------------------------------------------------------------------------ stop between steps
def test_a_signal_asks_for_a_stop_and_only_a_second_ctrl_c_forces_one(tmp_path):
    import signal

    from gaudp.training import StopBetweenSteps, TrainingInterrupted

    # Python's own Ctrl-C handler, also where this suite runs as a background job (SIGINT ignored)
    before = signal.getsignal(signal.SIGTERM), signal.signal(signal.SIGINT, signal.default_int_handler)
    stop = StopBetweenSteps()
    try:
        assert not stop.checkpoint_due(3, 4, 8)  # no signal: the periodic rule alone
        stop.stop_if_asked(tmp_path, 3, 8, tmp_path / "step_00000000")
        signal.raise_signal(signal.SIGINT)  # the first Ctrl-C asks; the step goes on
        signal.raise_signal(signal.SIGTERM)  # a supervisor's SIGTERM after it only repeats the request
        assert stop.signal_name == "SIGINT"
        assert stop.checkpoint_due(5, 4, 8)  # the step it stops after is checkpointed
        with pytest.raises(TrainingInterrupted, match="SIGINT after step 5; its checkpoint step_00000005"):
            stop.stop_if_asked(tmp_path, 5, 8, tmp_path / "step_00000005")
        assert stop.checkpoint_due(8, 4, 8)
        stop.stop_if_asked(tmp_path, 8, 8, tmp_path / "step_00000008")  # a finished run just ends
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)  # the second Ctrl-C: at once
    finally:
        stop.restore()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        signal.signal(signal.SIGINT, before[1])
    assert signal.getsignal(signal.SIGTERM) is before[0]


def test_a_disabled_stop_leaves_the_signals_alone():
    import signal

    from gaudp.training import StopBetweenSteps

    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        stop = StopBetweenSteps(enabled=False)  # a multi-process run: its ranks must stop on the same step
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
        assert not stop.checkpoint_due(3, 4, 8)
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # an ignored signal stays ignored
        StopBetweenSteps()
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)
