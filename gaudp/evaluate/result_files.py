"""The committed result files the tables are rendered from, found under a directory: evaluations'
results.json, policy_speed runs, the runner's reconstructor comparisons, any other JSON by pattern.

A damaged file is a one-line BadInputError naming it, never a silently shorter table.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from gaudp.errors import BadInputError
from gaudp.sim import TASKS


def protocol_of(result: dict) -> str:
    """The eval protocol a result belongs to: the plan's [[eval]] name ('' for a plan's main protocol). A cell
    trained with a plan's [train] set overrides (a probe's recipe, not the paper's) is a protocol of its own,
    named by them, so it never stands in a table for the plain recipe's cell."""
    plan = result.get("plan") or {}
    name = str(plan.get("protocol") or "")
    recipe = ", ".join(f"{k}={v}" for k, v in sorted((plan.get("train_set") or {}).items()))
    return f"{name} {recipe}".strip() if recipe else name


def find_results(root: str | os.PathLike, strict: bool = True) -> list[dict]:
    """Every results.json under `root` (the eval output dirs), each with its path added. A damaged file or one
    of a task we do not have is an error naming it; with strict=False (a browser of cells, where one bad file
    must not hide the others) it is skipped with a warning on stderr."""
    root = Path(root)
    if not root.is_dir():
        raise BadInputError(f"DIR: {root} is not a directory of eval results")
    out = []
    for p in sorted(root.rglob("results.json")):
        try:
            r = json.loads(p.read_text())
            if not isinstance(r, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as e:  # results.json is written atomically: this one was damaged
            problem = f"{p}: not a readable eval result ({e})"
        else:
            if "success_rate" not in r or "task" not in r:
                continue  # another tool's results.json
            problem = (
                "" if r["task"] in TASKS else f"{p}: task {r['task']!r} is not one of {', '.join(TASKS)}"
            )
        if problem and strict:
            raise BadInputError(problem)
        if problem:
            print(f"warning: {problem}; skipped", file=sys.stderr)
        else:
            r["path"] = str(p.parent)
            out.append(r)
    return out


def json_files(root: str | os.PathLike, pattern: str, what: str) -> list[tuple[Path, dict]]:
    """(path, parsed) of every file under `root` matching `pattern`; an unreadable one is a one-line error."""
    root, out = Path(root), []
    for p in sorted(root.rglob(pattern)) if root.is_dir() else []:
        try:
            out.append((p, json.loads(p.read_text())))
        except (OSError, ValueError) as e:
            raise BadInputError(f"{p}: not a readable {what} ({e})") from None
    return out


def find_speed_runs(root: str | os.PathLike) -> list[dict]:
    """Every policy_speed*.json under `root` (benchmarks/policy_speed.py --out), each with its path added."""
    return [
        {**run, "path": p.relative_to(root).as_posix()}
        for p, run in json_files(root, "policy_speed*.json", "policy_speed run")
        if run.get("benchmark") == "policy_speed"
    ]


def find_reliance_runs(root: str | os.PathLike) -> list[dict]:
    """Every input reliance run under `root`: the runner's (<plan>/<task>/<method>/reliance.json) and
    `gaudp-workbench reliance --out` files alike."""
    return [run for _, run in json_files(root, "reliance*.json", "input reliance run")]


def find_recon_compares(root: str | os.PathLike) -> list[dict]:
    """Every reconstructor comparison the runner published under `root` (<plan>/<task>/recon/compare.json)."""
    return [c for _, c in json_files(root, "recon/compare.json", "compare.json")]
