"""Subprocesses for the tests: one-thread child environments, a run that must succeed, and runs SIGKILLed at a
trigger (a progress marker or a moment) so that what they leave behind can be checked."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tests.helpers.paths import ROOT

CLI = [sys.executable, "-m", "workbench.cli"]


def child_env() -> dict[str, str]:
    """One thread per child: the killed and the uninterrupted run must do identical arithmetic."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}


def after(cond: Callable[[], bool], delay: float, arm: dict) -> Callable[[float], bool]:
    """A kill trigger that fires `delay` s after cond() first holds; the moment is kept in `arm`, which
    kill_at_points clears before each run."""

    def when(el: float) -> bool:
        if "t" not in arm and cond():
            arm["t"] = el
        return "t" in arm and el >= arm["t"] + delay

    return when


def kill_at_points(
    cmd: list[str],
    points: list[tuple[str, Callable[[float], bool]]],
    check: Callable[[], None],
    arm: dict,
    *,
    timeout: float,
    damage: str = "",
) -> tuple[int, int, list[str]]:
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


def run_until_killed(
    cmd: list[str], when: Callable[[float], bool], *, timeout: float = 600, cwd: Path = ROOT
) -> tuple[bool, str]:
    """Start `cmd` in its own process group; SIGKILL the group as soon as when(elapsed_s) is true.

    Returns (killed, output). killed is False when the command finished first (then it must have succeeded).
    """
    log = cwd / f".rel_{os.getpid()}_{time.monotonic_ns()}.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen(
            cmd, cwd=cwd, env=child_env(), stdout=fh, stderr=subprocess.STDOUT, start_new_session=True
        )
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
