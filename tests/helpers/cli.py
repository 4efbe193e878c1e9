"""The `gaudp-workbench` command line: argument lists for its commands, invoked in-process or as a subprocess."""

from __future__ import annotations

from collections.abc import Sequence

from typer.testing import CliRunner


def invoke(args: Sequence[str]):
    """Run `gaudp-workbench ARGS` through Typer's CliRunner; returns its Result (exit_code, output)."""
    from workbench.cli import app

    return CliRunner().invoke(app, list(args))


def error_of(result) -> str:
    """The one `error:` line a failed command printed (exit code 2); fails the test if there is not exactly one."""
    lines = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert result.exit_code == 2 and len(lines) == 1, (result.exit_code, result.output, result.exception)
    return lines[0]


def train_args(policy: str, data, out, *extra: str, steps: int = 3) -> list[str]:
    """The `train` arguments at the tiny preset on LiftBarrier-rf, on the CPU, without progress bars: one
    spelling for the in-process calls and the subprocess runs."""
    return [
        "train",
        "--policy",
        policy,
        "--task",
        "LiftBarrier-rf",
        "--data",
        str(data),
        "--preset",
        "tiny",
        "--steps",
        str(steps),
        "--device",
        "cpu",
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]


def train(policy: str, data, out, *extra: str, steps: int = 3):
    """`gaudp-workbench train` at the tiny preset on LiftBarrier-rf, on the CPU, without progress bars."""
    return invoke(train_args(policy, data, out, *extra, steps=steps))


def collect_args(task: str, out, *extra: str, episodes: int = 2) -> list[str]:
    """The `collect` arguments for `episodes` episodes of `task` into `out`, then `extra`."""
    return ["collect", "--task", task, "--episodes", str(episodes), "--out", str(out), *extra]
