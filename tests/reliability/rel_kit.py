"""Shared helpers for the reliability tests: tiny real artefacts, SIGKILL runners, and the tally that
becomes test-artifacts/reliability.json (kill points, fault cases and bad-input cases tried / passed)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
ARTIFACT = ROOT / "test-artifacts" / "reliability.json"
CLI = [sys.executable, "-m", "workbench.cli"]


def child_env() -> dict[str, str]:
    """One thread per child: the killed and the uninterrupted run must do identical arithmetic."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}


def tally(section: str, job: str, tried: int, passed: int, cases: list[str] | None = None) -> None:
    """Merge one job's counts into test-artifacts/reliability.json (atomic, under a file lock)."""
    from filelock import FileLock

    from gaudp.io import atomic_write_json

    ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(ARTIFACT) + ".lock"):
        data = json.loads(ARTIFACT.read_text()) if ARTIFACT.exists() else {}
        entry = {"tried": int(tried), "passed": int(passed), "at": time.strftime("%Y-%m-%dT%H:%M:%S")}
        if cases is not None:
            entry["cases"] = list(cases)
        data.setdefault(section, {})[job] = entry
        totals = {}
        for sec, jobs in data.items():
            if sec.startswith("_") or not isinstance(jobs, dict):
                continue
            totals[sec] = {"tried": sum(j["tried"] for j in jobs.values()),
                           "passed": sum(j["passed"] for j in jobs.values())}
        data["_totals"] = totals
        data["_updated"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        atomic_write_json(ARTIFACT, data)


def after(cond: Callable[[], bool], delay: float, arm: dict) -> Callable[[float], bool]:
    """A kill trigger that fires `delay` s after cond() first holds; the moment is kept in `arm`, which
    kill_at_points clears before each run."""

    def when(el: float) -> bool:
        if "t" not in arm and cond():
            arm["t"] = el
        return "t" in arm and el >= arm["t"] + delay

    return when


def kill_at_points(cmd: list[str], points: list[tuple[str, Callable[[float], bool]]], check: Callable[[], None],
                   arm: dict, *, timeout: float, damage: str = "") -> tuple[int, int, list[str]]:
    """Run `cmd` once per (name, trigger) point, SIGKILL it there, then run check() on what it left behind.

    Returns (tried, passed, notes); a run that finishes before its kill point ends the series.
    """
    tried = passed = 0
    notes: list[str] = []
    for name, when in points:
        arm.clear()
        killed, _ = run_until_killed(cmd, when, timeout=timeout)
        if not killed:
            notes.append(f"{name}: finished before the kill point")
            break
        tried += 1
        try:
            check()
            passed += 1
        except Exception as e:  # noqa: BLE001 - counted, then asserted by the caller
            notes.append(f"{name}: {damage}{type(e).__name__}: {e}")
    return tried, passed, notes


def run_until_killed(cmd: list[str], when: Callable[[float], bool], *, timeout: float = 600,
                     cwd: Path = ROOT) -> tuple[bool, str]:
    """Start `cmd` in its own process group; SIGKILL the group as soon as when(elapsed_s) is true.

    Returns (killed, output). killed is False when the command finished first (then it must have succeeded).
    """
    log = cwd / f".rel_{os.getpid()}_{time.monotonic_ns()}.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, cwd=cwd, env=child_env(), stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)
        t0 = time.monotonic()
        killed = False
        try:
            while proc.poll() is None:
                el = time.monotonic() - t0
                if el > timeout:
                    raise TimeoutError(f"{cmd}: still running after {timeout} s")
                if when(el):
                    os.killpg(proc.pid, signal.SIGKILL)
                    killed = True
                    break
                time.sleep(0.02)
            proc.wait(60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(60)
    out = log.read_text(errors="replace")
    log.unlink()
    if not killed and proc.returncode != 0:
        raise AssertionError(f"{cmd} failed (rc {proc.returncode}):\n{out[-3000:]}")
    return killed, out


def run_ok(cmd: list[str], timeout: float = 600) -> str:
    res = subprocess.run(cmd, cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{cmd}: rc {res.returncode}\n{res.stdout[-2000:]}\n{res.stderr[-3000:]}"
    return res.stdout + res.stderr


def count_lines(path: Path) -> int:
    try:
        return sum(1 for ln in path.read_text().splitlines() if ln.strip())
    except OSError:
        return 0


def synthetic_store(path: Path, task: str = "LiftBarrier-rf", arms: int = 2, T: int = 12, h: int = 32,
                    w: int = 40, episodes: int = 2, seed: int = 0):
    """A small real episode store (random pixels, real zarr layout) for training and CLI tests."""
    from gaudp.data import Episode, EpisodeStore, StoreSpec

    cams = [f"head_camera_agent{i}" for i in range(arms)]
    spec = StoreSpec(task, "fast", arms, {c: (h, w) for c in cams}, cams)
    store = EpisodeStore.create_or_open(path, spec)
    rng = np.random.default_rng(seed)
    K = np.array([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]], np.float32)
    for s in range(episodes):
        store.write_episode(Episode(
            seed=s, success=True,
            rgb={c: rng.integers(0, 255, (T, h, w, 3), dtype=np.uint8) for c in cams},
            depth={c: rng.uniform(0.5, 1.5, (T, h, w)).astype(np.float32) for c in cams},
            K={c: np.repeat(K[None], T, 0) for c in cams},
            world_from_cam={c: np.repeat(np.eye(4, dtype=np.float32)[None], T, 0) for c in cams},
            qpos=rng.normal(size=(T, arms, 9)).astype(np.float32),
            state=rng.normal(size=(T, arms * 8)).astype(np.float32),
            action=rng.normal(size=(T, arms * 8)).astype(np.float32),
        ))
    return store


def tiny_record(T: int = 3, A: int = 2, H: int = 16, W: int = 20, task: str = "LiftBarrier-rf"):
    """A small EpisodeRecord with cameras, images, joints and a Gaussian field (for server / record tests)."""
    from gaudp.types import Camera, EpisodeRecord, StepRecord

    rng = np.random.default_rng(0)
    K = np.array([[20.0, 0, W / 2], [0, 20.0, H / 2], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, 3] = (0.0, 0.0, 1.0)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    cams = {f"head_camera_agent{a}": Camera(K=K, world_from_cam=pose, width=W, height=H,
                                            name=f"head_camera_agent{a}") for a in range(A)}
    steps = []
    for t in range(T):
        n = 50
        g = {"means": rng.normal(size=(n, 3)).astype(np.float32) * 0.1,
             "quats": np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)),
             "scales": np.full((n, 3), 0.01, np.float32), "opacities": np.full(n, 0.9, np.float32),
             "colors": rng.uniform(size=(n, 3)).astype(np.float32)}
        steps.append(StepRecord(
            step=t, success=t == T - 1,
            rgb={c: rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for c in cams},
            depth={c: np.ones((H, W), np.float32) for c in cams},
            qpos=np.zeros((A, 9), np.float32), action=np.zeros((A, 8), np.float32),
            gaussians=g if t == 0 else None, gaussians_frame_world_from=np.eye(4) if t == 0 else None))
    return EpisodeRecord(task=task, seed=0, cameras=cams, agent_names=[f"panda-{a}" for a in range(A)],
                         steps=steps, success=True, source="test")
