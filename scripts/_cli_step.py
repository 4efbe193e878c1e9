"""A study script's step: one `gaudp-workbench` command, its output appended to a log."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(argv: list[str], log: Path) -> None:
    """One CLI step, its output appended to `log`; a failure stops the study with the log's name."""
    log.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "workbench.cli", *argv]
    print("$ gaudp-workbench " + " ".join(argv), flush=True)
    with open(log, "ab") as fh:
        if subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT) != 0:
            sys.exit(f"error: step failed; see {log}")
