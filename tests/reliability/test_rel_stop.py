"""Stopping, as opposed to killing: Ctrl-C or SIGTERM stops a policy or reconstructor training after the step it
is on, with a checkpoint of that step (off the periodic schedule), and the rerun equals an uninterrupted run bit
for bit; the experiment runner stopped by SIGTERM gives its running training the time to write that checkpoint."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from gaudp.experiments.jobs import build_jobs
from gaudp.experiments.markers import log_path, marker_path
from gaudp.experiments.plan import load_plan
from gaudp.io import atomic_write_json
from gaudp.training.interrupt import INTERRUPTED_EXIT
from tests.experiments.test_experiments_runner import TINY_PLAN, _write_plan
from tests.helpers.cli import train_args
from tests.helpers.paths import ROOT
from tests.helpers.processes import CLI, child_env, count_lines, run_ok
from tests.helpers.store import synthetic_store
from tests.reliability.test_rel_kill import (
    _final_state,
    _latest_step,
    _recon_cmd,
    _recon_final,
    _recon_latest,
    _same_tree,
)

STEPS = 40
NO_PERIODIC = ("--set", "train.ckpt_every=1000")  # so every checkpoint before the last is a stop's own


def _last_logged_step(run: Path) -> int:
    return json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])["step"]


def _default_sigint() -> None:
    """In the child: Ctrl-C's default, which a suite run as a background job (SIGINT ignored) would pass on."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _stop_after(cmd: list[str], run: Path, lines: int, sig: signal.Signals) -> subprocess.CompletedProcess:
    """Start `cmd`; send `sig` to it alone (not its group) once its metrics log has `lines` lines. A child
    still running when the test fails is killed (a runner's children die with it)."""
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=_default_sigint,
    )
    try:
        deadline = time.monotonic() + 300
        while count_lines(run / "metrics.jsonl") < lines:
            assert proc.poll() is None, f"finished before step {lines}: {proc.stderr.read().decode()[-2000:]}"
            assert time.monotonic() < deadline
            time.sleep(0.005)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    return subprocess.CompletedProcess(cmd, proc.returncode, out.decode(), err.decode())


@pytest.mark.slow
def test_a_stopped_training_checkpoints_its_step_and_resumes_bit_for_bit(tmp_path: Path) -> None:
    data = synthetic_store(tmp_path / "store").path
    ref, run = tmp_path / "ref", tmp_path / "stopped"
    run_ok([*CLI, *train_args("dp", data, ref, "--seed", "3", steps=STEPS)])
    cmd = [*CLI, *train_args("dp", data, run, "--seed", "3", *NO_PERIODIC, steps=STEPS)]

    stopped_at = []
    for sig, lines in ((signal.SIGINT, 3), (signal.SIGTERM, 0)):
        lines = lines or stopped_at[-1] + 3  # the second stop comes three steps into the resumed run
        res = _stop_after(cmd, run, lines, sig)
        assert res.returncode == INTERRUPTED_EXIT, res.stderr[-2000:]
        step = _last_logged_step(run)
        assert lines <= step < STEPS
        assert _latest_step(run) == step  # the checkpoint is the step it stopped after
        assert (run / "checkpoints" / f"step_{step:08d}").is_dir()
        assert f"stopped: {run}: {sig.name} after step {step}" in res.stderr
        stopped_at.append(step)

    run_ok(cmd)
    want, got = _final_state(ref, STEPS), _final_state(run, STEPS)
    assert {k: _same_tree(want[k], got[k]) for k in want} == dict.fromkeys(want, True)


@pytest.mark.slow
def test_a_stopped_reconstructor_training_checkpoints_its_step_and_resumes_bit_for_bit(
    tmp_path: Path,
) -> None:
    steps, scenes = 12, tmp_path / "scenes"

    def cmd(out: Path) -> list[str]:  # no periodic checkpoint before the last step
        argv = _recon_cmd(scenes, out, steps)
        argv[argv.index("--ckpt-every") + 1] = str(steps)
        return argv

    ref, run = tmp_path / "ref", tmp_path / "stopped"
    run_ok(cmd(ref))  # renders the tiny scene set once; later runs find it complete
    res = _stop_after(cmd(run), run, 3, signal.SIGTERM)
    assert res.returncode == INTERRUPTED_EXIT, res.stderr[-2000:]
    step = _last_logged_step(run)
    assert 3 <= step < steps and _recon_latest(run) == f"step_{step:07d}.ckpt"
    run_ok(cmd(run))
    want, got = _recon_final(ref, steps), _recon_final(run, steps)
    assert {k: _same_tree(want[k], got[k]) for k in want} == dict.fromkeys(want, True)


# one DP cell whose training does not end before the runner is stopped
PLAN = (
    TINY_PLAN.replace('["dp", "gaudp"]', '["dp"]')
    + '[train]\nsteps = 100000\nset = { "train.ckpt_every" = 100000 }\n'
)


@pytest.mark.slow
def test_a_runner_stopped_by_sigterm_lets_its_training_checkpoint_the_step_it_is_on(tmp_path: Path) -> None:
    plan, workdir = _write_plan(tmp_path, PLAN), tmp_path / "w"
    train = "train/LiftBarrier-rf/dp"
    job = build_jobs(load_plan(plan), workdir)[train]
    synthetic_store(workdir / "data" / "LiftBarrier-rf")  # the store the plan's collect job writes, done
    atomic_write_json(marker_path(workdir, "collect/LiftBarrier-rf"), {"id": "collect/LiftBarrier-rf"})
    run = Path(job.out)
    argv = [*CLI, "reproduce", str(plan), "--workdir", str(workdir), "--results", str(tmp_path / "results")]
    res = _stop_after([*argv, "--only", train, "--jobs", "1", "--no-live"], run, 3, signal.SIGTERM)
    assert res.returncode == INTERRUPTED_EXIT, res.stderr[-2000:]
    assert "stopped: SIGTERM after 0 job(s) finished; the running jobs were given SIGTERM" in res.stderr
    step = _last_logged_step(run)
    assert step >= 3 and _latest_step(run) == step  # SIGKILLed at once, it would have no checkpoint
    assert "SIGTERM after step" in log_path(workdir, train).read_text()
