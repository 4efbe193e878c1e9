"""Collection: bad input leaves stores untouched; SIGKILL mid-episode then resume gives exactly N episodes;
two-pass re-rendering reproduces the live frames; every task's expert solves seed 0 (slow tier)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gaudp.data.store import MANIFEST, EpisodeStore
from gaudp.experts.collect import store_spec
from gaudp.sim import TASKS
from gaudp.sim.observe import DEPTH_QUANTUM_M
from tests.helpers.cli import collect_args
from tests.helpers.paths import ROOT
from tests.helpers.processes import CLI
from tests.helpers.store import spec_episode


def _app():
    from workbench.cli import app

    return app


def _tree(path: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(path)): p.read_bytes()
        for p in sorted(path.rglob("*"))
        if p.is_file() and not p.name.endswith(".lock")
    }


def test_bad_input_one_line_errors_and_store_unchanged(tmp_path: Path) -> None:
    runner = CliRunner()
    app = _app()
    store_dir = tmp_path / "lift"
    spec = store_spec("LiftBarrier-rf", "fast")
    EpisodeStore.create_or_open(store_dir, spec).write_episode(spec_episode(spec, 0))
    before = _tree(store_dir)

    cases = [
        (collect_args("LiftBarrier-rf", store_dir, episodes=0), "--episodes"),
        (collect_args("TwoRobotsStackCube-rf", store_dir), "task"),
        (collect_args("LiftBarrier-rf", store_dir, "--profile", "paper"), "profile"),
        (collect_args("NoSuchTask-rf", tmp_path / "new"), "NoSuchTask-rf"),
        (collect_args("LiftBarrier-rf", tmp_path / "new", "--profile", "ugly"), "ugly"),
    ]
    for args, needle in cases:
        res = runner.invoke(app, args)
        assert res.exit_code == 2, (args, res.output)
        lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], res.output
    assert _tree(store_dir) == before
    assert not (tmp_path / "new").exists()

    # a corrupt (truncated) manifest: a one-line error from both commands, and the bytes stay as they were
    (store_dir / MANIFEST).write_bytes(before[MANIFEST][: len(before[MANIFEST]) // 2])
    damaged = _tree(store_dir)
    for args in (
        collect_args("LiftBarrier-rf", store_dir),
        ["dataset", "info", str(store_dir)],
    ):
        res = runner.invoke(app, args)
        assert res.exit_code == 2 and res.output.startswith("error:") and "store.json" in res.output, (
            res.output
        )
        assert len(res.output.strip().splitlines()) == 1
    assert _tree(store_dir) == damaged


def test_dataset_info_prints_counts_and_cameras(tmp_path: Path) -> None:
    spec = store_spec("CameraAlignment-rf", "fast")
    store = EpisodeStore.create_or_open(tmp_path / "s", spec)
    store.write_episode(spec_episode(spec, 3, T=5))
    store.write_episode(spec_episode(spec, 4, T=7))
    store.record_failure(5, "task predicate false at the end")
    res = CliRunner().invoke(_app(), ["dataset", "info", str(tmp_path / "s"), "--verify"])
    assert res.exit_code == 0, res.output
    assert "episodes  2  steps 12  success 2/2" in res.output and "(not stored) 1" in res.output
    assert "head_camera_agent2 128x96" in res.output and "checksums ok" in res.output


def _collect_cmd(out: Path, n: int) -> list[str]:
    return [*CLI, *collect_args("LiftBarrier-rf", out, "--quiet", episodes=n)]


@pytest.mark.slow
def test_sigkill_mid_episode_then_resume_gives_exactly_n(tmp_path: Path) -> None:
    out, n = tmp_path / "store", 3
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        _collect_cmd(out, n),
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        deadline = time.time() + 400
        while time.time() < deadline:
            m = out / MANIFEST
            if m.exists() and len(json.loads(m.read_text())["episodes"]) >= 1:
                break
            assert proc.poll() is None, proc.stdout.read().decode()[-2000:]
            time.sleep(0.2)
        else:
            pytest.fail("first episode never committed")
        time.sleep(1.0)  # inside the second episode (planning or re-rendering, several seconds each)
        assert proc.poll() is None, "collection finished before it could be killed"
        committed = len(json.loads((out / MANIFEST).read_text())["episodes"])
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    mid = EpisodeStore.open(out)
    assert committed <= len(mid) < n  # the half-done episode is invisible (a commit may race the kill)
    mid.verify()

    res = subprocess.run(_collect_cmd(out, n), cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    store = EpisodeStore.open(out)
    assert len(store) == n
    seeds = [e["seed"] for e in store.episodes]
    assert len(set(seeds)) == n and all(e["success"] for e in store.episodes)
    store.verify()
    assert sorted(os.listdir(out / "episodes")) == sorted(e["name"] for e in store.episodes)
    assert not any((out / "tmp").iterdir())
    ep = store.read_episode(n - 1)
    assert (
        ep.rgb["head_camera_agent0"].shape == (ep.length, 96, 128, 3)
        and ep.rgb["head_camera_agent0"].std() > 5
    )
    assert ep.state.shape == (ep.length, 16) and np.all(np.abs(ep.state[:, 7]) <= 1)
    # state's gripper is the command in effect before the action: action[t-1]'s gripper
    assert np.allclose(ep.state[1:, 7], ep.action[:-1, 7]) and ep.state[0, 7] == 1.0


@pytest.mark.slow
def test_two_pass_rerender_matches_live_frames() -> None:
    from gaudp.experts.collect import render_states, run_expert
    from gaudp.sim import make_env

    live = make_env("LiftBarrier-rf", "fast", render=True)
    other = make_env("LiftBarrier-rf", "fast", render=True)
    run = run_expert(live, 2, save_states=True, render=True)
    assert run.success
    keep = list(range(0, run.length, 15))
    run.env_states = [run.env_states[i] for i in keep]
    frames = render_states(other, run)
    for f, i in zip(frames, keep, strict=True):
        for cam, d in f["cameras"].items():
            ref = run.frames[i]["cameras"][cam]
            assert np.abs(d["rgb"].astype(int) - ref["rgb"].astype(int)).mean() < 0.5, (i, cam)
            assert np.abs(d["depth"] - ref["depth"]).max() <= DEPTH_QUANTUM_M + 1e-6  # one stored millimetre
    live.close()
    other.close()


@pytest.mark.slow
@pytest.mark.parametrize(
    "task",
    list(TASKS),
)
def test_expert_episode_succeeds_by_task_predicate(task: str) -> None:
    from gaudp.experts.collect import run_expert
    from gaudp.sim import make_env

    env = make_env(task, "fast", render=False)
    run = run_expert(env, 0, save_states=False)
    assert run.success, run.reason
    assert bool(env.unwrapped.evaluate()["success"][0])
    assert run.length <= env.unwrapped.SPEC.max_episode_steps
    env.close()
