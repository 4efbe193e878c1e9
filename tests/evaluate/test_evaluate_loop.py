"""The closed loop without pictures: a replayed expert episode succeeds by the task's own predicate, doing
nothing (or stopping the expert half way) fails, through the same rollout and eval code; an eval killed
mid-run and resumed ends with exactly N episode results; bad input is one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gaudp.evaluate import HoldSource, ReplaySource, RolloutConfig, rollout
from gaudp.evaluate.episode_log import EPISODES_FILE, read_episodes
from tests.helpers.paths import ROOT

TASK = "LiftBarrier-rf"


def _eval_args(source: str, out: Path, *extra: str) -> list[str]:
    """`eval` of `source` on TASK into `out` without progress bars, then each test's own options."""
    return ["eval", "--task", TASK, "--source", source, "--out", str(out), "--no-progress", *extra]


@pytest.fixture(scope="module")
def plan_env():
    from gaudp.sim import make_env

    env = make_env(TASK, render=False)
    yield env
    env.close()


@pytest.fixture(scope="module")
def expert_run(plan_env):
    from gaudp.experts.collect import run_expert

    run = run_expert(plan_env, 1000, save_states=False)
    assert run.success, run.reason
    return run


def test_replayed_expert_succeeds_hold_fails(plan_env, expert_run) -> None:
    cfg = RolloutConfig(record_frames=False)
    rec = rollout(plan_env, ReplaySource(expert_run.actions, 2), 1000, cfg)
    assert rec.success and rec.steps[-1].success
    assert rec.meta["first_success_step"] == rec.num_steps - 1 <= expert_run.length
    np.testing.assert_allclose(rec.steps[0].action.reshape(-1), expert_run.actions[0])
    assert rec.steps[0].info["tcp_pos"].shape == (2, 3)

    rec = rollout(plan_env, HoldSource(), 1000, RolloutConfig(record_frames=False, max_steps=120))
    assert not rec.success and rec.num_steps == 120 and "no success" in rec.steps[-1].info["failure"]
    assert not any(s.success for s in rec.steps)

    # the predicate, not the source, decides: the expert's first 40 actions (before the lift) fail
    half = ReplaySource(expert_run.actions[:40], 2)
    rec = rollout(plan_env, half, 1000, RolloutConfig(record_frames=False, max_steps=120))
    assert not rec.success


def test_chunk_protocol_checks_only_at_chunk_ends(plan_env, expert_run) -> None:
    """RoboFactory's protocol: success counts only when a chunk ends; a source whose chunks never end in
    time (one chunk longer than the episode) is judged a failure even though the predicate held."""
    from gaudp.evaluate.sources import Act

    class LongChunks(ReplaySource):
        def act(self, obs):
            a = super().act(obs)
            return Act(action=a.action, chunk_end=False)

    rec = rollout(
        plan_env,
        LongChunks(expert_run.actions, 2),
        1000,
        RolloutConfig(record_frames=False, max_steps=expert_run.length, success_check="chunk"),
    )
    assert not rec.success and rec.meta["first_success_step"] is not None
    assert "between chunk checks" in rec.steps[-1].info["failure"]


@pytest.mark.slow
def test_cli_eval_expert_and_hold(tmp_path: Path) -> None:
    from workbench.cli import app

    runner = CliRunner()
    res = runner.invoke(app, _eval_args("expert", tmp_path / "expert", "--episodes", "2", "--record", "none"))
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "expert" / "results.json").read_text())
    assert s["successes"] == 2 and s["mean_steps_to_success"] > 10
    res = runner.invoke(
        app, _eval_args("hold", tmp_path / "hold", "--episodes", "2", "--max-steps", "60", "--record", "none")
    )
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "hold" / "results.json").read_text())
    assert s["successes"] == 0 and s["wilson95"][0] == 0.0 and s["mean_steps_to_success"] is None
    assert "| LiftBarrier-rf | hold |" in (tmp_path / "hold" / "results.md").read_text()

    res = runner.invoke(app, ["results", str(tmp_path), "--out", str(tmp_path / "tables")])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "tables" / "RESULTS.md").read_text()
    lines: dict[str, str] = {}  # first row of each method: the main comparison table
    for ln in md.splitlines():
        if ln.startswith("| "):
            lines.setdefault(ln.split(" | ")[0].lstrip("| "), ln)
    eff = [ln for ln in md.splitlines() if ln.startswith("| DP | 4.8 |")]
    assert "| 72% | -" in lines["GauDP"] and "19.67%" in lines["GauDP"]  # paper beside ours (not evaluated)
    assert "100% [34-100] n=2" in lines["Expert (scripted replay)"]
    assert "0% [0-66] n=2" in lines["Do nothing (hold)"]
    assert eff == []  # no evaluation recorded a training time or call rate: no efficiency table of dashes
    png = (tmp_path / "tables" / "results.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.mark.slow
def test_killed_eval_resumes_to_exactly_n(tmp_path: Path) -> None:
    from workbench.cli import app

    out, n = tmp_path / "ev", 12
    args = [
        sys.executable,
        "-m",
        "workbench.cli",
        *_eval_args(
            "hold", out, "--episodes", str(n), "--max-steps", "200", "--record", "none", "--workers", "2"
        ),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    path = out / EPISODES_FILE
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(read_episodes(path)[0]) < 2:
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGKILL)  # the coordinator and its workers, mid-run
    finally:
        proc.wait(30)
    before = len(read_episodes(path)[0])
    assert 2 <= before < n, before
    with open(path, "a") as f:
        f.write('{"seed": 10')  # a line torn by the kill
    res = CliRunner().invoke(app, args[3:-2])  # resume in this process (one worker)
    assert res.exit_code == 0, res.output
    rows = [json.loads(ln) for ln in path.read_text().splitlines()]
    seeds = sorted(r["seed"] for r in rows)
    assert seeds == list(range(1000, 1000 + n))
    s = json.loads((out / "results.json").read_text())
    assert s["episodes"] == n and s["successes"] == 0


def test_bad_input_one_line(tmp_path: Path) -> None:
    from workbench.cli import app

    runner = CliRunner()
    cases = [
        (["--robustness", "fog"], "lighting, distractors, camera-jitter"),
        (["--record", "some"], "--record"),
        (["--episodes", "0"], "--episodes"),
        (["--source", "policy"], "--ckpt"),
        (["--task", "NoSuchTask-rf"], "NoSuchTask-rf"),
    ]
    for extra, needle in cases:
        res = runner.invoke(app, _eval_args("hold", tmp_path / "x", *extra))
        out = res.output
        assert res.exit_code == 2, (extra, out)
        lines = [ln for ln in out.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], (extra, out)


@pytest.mark.slow
def test_expert_under_every_perturbation_two_workers(tmp_path: Path) -> None:
    """End to end: rendered expert replay under lighting + distractors + camera jitter, two worker processes,
    failures recorded; the open-loop expert ignores pictures, so only distractors could make it fail."""
    from workbench.cli import app

    out = tmp_path / "rob"
    robustness = ["--robustness", "lighting", "--robustness", "distractors", "--robustness", "camera-jitter"]
    res = CliRunner().invoke(
        app, _eval_args("expert", out, "--episodes", "4", "--workers", "2", *robustness, "--record", "all")
    )
    assert res.exit_code == 0, res.output
    s = json.loads((out / "results.json").read_text())
    assert s["episodes"] == 4 and s["robustness"] == ["lighting", "distractors", "camera-jitter"]
    assert s["successes"] >= 3
    rows = [json.loads(ln) for ln in (out / EPISODES_FILE).read_text().splitlines()]
    assert sorted(r["seed"] for r in rows) == [1000, 1001, 1002, 1003]
    assert all(len(r["records"]) == 2 and all(Path(p).is_file() for p in r["records"]) for r in rows)
