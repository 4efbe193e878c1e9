"""What a finished job leaves under results/<plan>/: an evaluated cell, a reconstructor comparison, an input
reliance measurement, each with its paths made relative to the checkout (so the files read the same on any
clone) and written atomically (results.json / compare.json last: the item counts as published from there);
and the git commit of exactly those files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from gaudp.errors import BadInputError, MismatchError
from gaudp.experiments.jobs import Job, reliance_file
from gaudp.experiments.plan import Plan
from gaudp.io import atomic_copy, atomic_write_json, relative_to_root


def publish_cell(results: Path, plan: Plan, job: Job, compute: dict) -> list[Path]:
    """An evaluated cell (results.json with `compute`, the seconds of every job it needed; episodes.jsonl) into
    results/<plan>/<task>/<method>[@protocol]/, paths inside the checkout made relative."""
    src = Path(job.out)
    dst = results / job.task / src.name  # the cell's folder: method[@protocol]
    dst.mkdir(parents=True, exist_ok=True)
    res = read_json(src / "results.json")
    for key in (
        "ckpt",
        "run_dir",
    ):  # inside the checkout: relative, so the file reads the same on any clone
        if res.get(key):
            res[key] = relative_to_root(res[key], Path.cwd())
    res["compute"] = compute
    protocol = job.id.partition("@")[2]
    res["plan"] = {
        "name": plan.name,
        "preset": plan.preset,
        "method": job.method,
        "protocol": protocol,
        **({"train_set": plan.train.overrides} if plan.train.overrides else {}),
    }
    atomic_copy(src / "episodes.jsonl", dst / "episodes.jsonl")
    atomic_write_json(dst / "results.json", res)  # last: the cell counts as published from here
    return [dst / "results.json", dst / "episodes.jsonl"]


def publish_compare(results: Path, plan: Plan, job: Job) -> list[Path]:
    """A task's reconstructor comparison (compare.json, compare.md) into results/<plan>/<task>/recon/,
    checkpoint and store paths inside the checkout made relative."""
    src, dst = Path(job.out), results / job.task / "recon"
    dst.mkdir(parents=True, exist_ok=True)
    res = read_json(src / "compare.json")
    for key in ("a", "b", "data"):
        if res.get(key):
            res[key] = relative_to_root(res[key], Path.cwd())
    res["plan"] = {"name": plan.name, "preset": plan.preset}
    atomic_copy(src / "compare.md", dst / "compare.md")
    atomic_write_json(dst / "compare.json", res)  # last: the comparison counts as published from here
    return [dst / "compare.json", dst / "compare.md"]


def publish_reliance(results: Path, plan: Plan, job: Job) -> list[Path]:
    """A cell's input reliance into results/<plan>/<task>/<method>/reliance.json, the store's path made
    relative. The file records what was measured (windows, denoising steps, parameters); one that does
    not match the job's protocol is refused rather than published under it."""
    res = read_json(Path(job.out) / "reliance.json")
    off = {k: (v, res.get(k)) for k, v in job.protocol.items() if res.get(k) != v}
    if off:
        raise MismatchError(f"{job.id}: {job.out}/reliance.json was measured under other settings: {off}")
    dst = reliance_file(results, job.task, job.method)
    dst.parent.mkdir(parents=True, exist_ok=True)
    res["store"] = relative_to_root(res["store"], Path.cwd())
    res["plan"] = {"name": plan.name, "preset": plan.preset}
    atomic_write_json(dst, res)
    return [dst]


def export_in_place(out: str) -> bool:
    """An export's folder holds its weights and their description (meta.json for a policy, config.json for a
    reconstructor), in the runner's checkout (relative paths from its cwd)."""
    o = Path(out)
    return (o / "model.safetensors").exists() and ((o / "meta.json").exists() or (o / "config.json").exists())


def commit_results(paths: list[Path], message: str, attempts: int = 20) -> bool:
    """git add + commit exactly these paths (nothing else staged goes in); a no-op outside a git checkout.
    Another git process holding the index (a second runner, an editor) is waited for; a commit that still
    fails is reported, never raised: the result files stay on disk for the next commit."""
    paths = [Path(p).resolve() for p in paths]
    top = subprocess.run(
        ["git", "rev-parse", "--show-toplevel"], cwd=paths[0].parent, capture_output=True, text=True
    )
    if top.returncode != 0:
        return False
    root = top.stdout.strip()
    rel = [os.path.relpath(p, root) for p in paths]
    for _ in range(attempts):
        add = subprocess.run(["git", "add", "--", *rel], cwd=root, capture_output=True, text=True)
        if add.returncode == 0:
            done = subprocess.run(
                ["git", "commit", "-q", "-m", message, "--", *rel], cwd=root, capture_output=True, text=True
            )
            if done.returncode == 0 or "nothing" in done.stdout + done.stderr:
                return True
            if "index.lock" not in done.stderr:
                break
        elif "index.lock" not in add.stderr:
            break
        time.sleep(0.5)
    print(f"warning: could not commit {', '.join(rel)}; they are on disk", file=sys.stderr)
    return False


def uncommitted_files(folder: Path) -> list[Path]:
    """The files under `folder` that git reports as changed or untracked; [] outside a git checkout."""
    status = subprocess.run(
        ["git", "status", "--porcelain", "-z", "--untracked-files=all", "--", "."],
        cwd=folder,
        capture_output=True,
        text=True,
    )
    if status.returncode != 0:
        return []
    top = subprocess.run(
        ["git", "rev-parse", "--show-toplevel"], cwd=folder, capture_output=True, text=True
    ).stdout.strip()
    # -z: 'XY path' entries split by NUL, names unquoted (spaces, non-ASCII); a rename's entry is followed
    # by its old name
    entries, paths = iter(status.stdout.split("\0")), []
    for entry in entries:
        if len(entry) > 3:
            paths.append(Path(top) / entry[3:])
            if entry[0] in "RC":
                next(entries, None)
    return [p for p in paths if p.is_file()]


def read_json(path: Path) -> dict:
    """A job's JSON output or marker; unreadable is a one-line error naming the file."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise BadInputError(f"{path}: unreadable ({e})") from None
