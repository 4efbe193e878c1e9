"""Interruption: real subprocesses SIGKILLed at progress markers and at seeded-random moments, then the same
command rerun; the result equals an uninterrupted run and nothing half-written is ever visible.

Counts of kill points tried / passed per job go to test-artifacts/reliability.json (section kill_points).
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from gaudp.data.store import MANIFEST, EpisodeStore
from tests.helpers.cli import collect_args, train_args
from tests.helpers.policy import tiny_dp
from tests.helpers.processes import CLI, after, count_lines, kill_at_points, run_ok
from tests.helpers.store import synthetic_store
from tests.helpers.tally import tally


# ------------------------------------------------------------------------------------------ policy training
def _train_cmd(data: Path, out: Path, steps: int) -> list[str]:
    return [*CLI, *train_args("dp", data, out, "--seed", "3", steps=steps)]


def _latest_step(run: Path) -> int:
    try:
        return int(json.loads((run / "checkpoints" / "latest.json").read_text())["step"])
    except (OSError, ValueError, KeyError):
        return 0


def _check_run_consistent(run: Path) -> None:
    """What a reader sees after a kill: a loadable latest checkpoint (or none), parseable JSON files."""
    from gaudp.policy.checkpoint import load_policy, resolve_checkpoint

    for f in ("config.json", "summary.json"):
        if (run / f).exists():
            json.loads((run / f).read_text())
    ckpt = resolve_checkpoint(run)
    if ckpt is not None:
        load_policy(ckpt, task="LiftBarrier-rf", num_arms=2, kind="dp")
        torch.load(ckpt / "train_state.pt", weights_only=False)


def _final_state(run: Path, step: int) -> dict:
    ck = run / "checkpoints" / f"step_{step:08d}"
    st = torch.load(ck / "train_state.pt", weights_only=False)
    losses = [
        (json.loads(x)["step"], json.loads(x)["loss"], json.loads(x)["lr"])
        for x in (run / "metrics.jsonl").read_text().splitlines()
        if x.strip()
    ]
    return {
        "model": load_file(ck / "model.safetensors"),
        "ema": load_file(ck / "ema.safetensors"),
        "optim": st["optimizer"],
        "sched": st["scheduler"],
        "ema_step": st["ema_step"],
        "metrics": losses,
    }


def _report(job: str, points, tried: int, passed: int, notes: list[str], same: bool, differs: str) -> None:
    """How every kill series ends: a rerun that differs from the uninterrupted one fails them all; tally, assert."""
    if not same:
        passed = 0
        notes.append(differs)
    tally("kill_points", job, tried, passed, [p[0] for p in points[:tried]])
    assert tried == len(points) and passed == tried, notes


def _same_tree(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same_tree(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same_tree(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.mark.slow
def test_policy_training_survives_sigkill_bit_for_bit(tmp_path: Path) -> None:
    data = synthetic_store(tmp_path / "store").path
    steps = 12  # tiny preset: checkpoint every 4 steps
    ref = tmp_path / "ref"
    run_ok(_train_cmd(data, ref, steps))
    want = _final_state(ref, steps)

    rng = random.Random(9)
    run = tmp_path / "killed"
    metrics = run / "metrics.jsonl"
    r1, r2 = rng.randint(5, 7), rng.randint(9, 11)
    d1, d2 = rng.uniform(0, 0.15), rng.uniform(0, 0.15)
    arm: dict = {}

    def after_lines(n: int, delay: float):
        return after(lambda: count_lines(metrics) >= n, delay, arm)

    points = [
        ("2 steps in, before the first checkpoint", after_lines(2, 0.0)),
        ("right after the step-4 checkpoint is published", lambda el: _latest_step(run) >= 4),
        (f"seeded random: {d1:.2f} s after step {r1}", after_lines(r1, d1)),
        (f"seeded random: {d2:.2f} s after step {r2}", after_lines(r2, d2)),
    ]
    tried, passed, notes = kill_at_points(
        _train_cmd(data, run, steps),
        points,
        lambda: _check_run_consistent(run),
        arm,
        timeout=300,
        damage="inconsistent after kill: ",
    )
    run_ok(_train_cmd(data, run, steps))
    got = _final_state(run, steps)
    same = {k: _same_tree(want[k], got[k]) for k in want}
    differs = f"final state differs from the uninterrupted run: {same}"
    _report("policy_training", points, tried, passed, notes, all(same.values()), differs)


# --------------------------------------------------------------------------------------------- collection
def _collect_cmd(out: Path, n: int) -> list[str]:
    return [*CLI, *collect_args("LiftBarrier-rf", out, "--quiet", episodes=n)]


def _committed(out: Path) -> int:
    try:
        return len(json.loads((out / MANIFEST).read_text())["episodes"])
    except (OSError, ValueError, KeyError):
        return 0


def _writing(out: Path) -> bool:
    tmp = out / "tmp"
    try:
        return any(tmp.iterdir())
    except OSError:
        return False


def _episodes(out: Path) -> dict[int, dict]:
    store = EpisodeStore.open(out)
    res = {}
    for i, e in enumerate(store.episodes):
        ep = store.read_episode(i)
        res[int(e["seed"])] = {"length": ep.length, "success": ep.success, "arrays": ep.arrays()}
    return res


@pytest.mark.slow
def test_collection_survives_sigkill_same_episodes(tmp_path: Path) -> None:
    import numpy as np

    n = 2
    ref = tmp_path / "ref"
    run_ok(_collect_cmd(ref, n))
    want = _episodes(ref)

    out = tmp_path / "killed"
    rng = random.Random(5)
    delay = rng.uniform(1.0, 6.0)
    arm: dict = {}
    after_commit = after(lambda: _committed(out) >= 1, delay, arm)
    points = [
        ("while episode 0 is being written (tmp/ populated)", lambda el: _writing(out)),
        ("the instant episode 0 is published", lambda el: _committed(out) >= 1),
        (f"seeded random: {delay:.2f} s after a commit (inside the next episode)", after_commit),
    ]

    def check() -> None:
        store = EpisodeStore.open(out)
        assert len(store) <= n
        store.verify()  # every listed episode decodes with good checksums

    tried, passed, notes = kill_at_points(
        _collect_cmd(out, n), points, check, arm, timeout=400, damage="store damaged after kill: "
    )
    run_ok(_collect_cmd(out, n))
    got = _episodes(out)
    ok = got.keys() == want.keys() and all(
        got[s]["length"] == want[s]["length"]
        and got[s]["success"] == want[s]["success"]
        and got[s]["arrays"].keys() == want[s]["arrays"].keys()
        and all(np.array_equal(got[s]["arrays"][k], want[s]["arrays"][k]) for k in want[s]["arrays"])
        for s in want
    )
    leftovers = sorted(p.name for p in (out / "episodes").iterdir()) != sorted(f"ep_{s:07d}" for s in got)
    differs = (
        f"episodes differ from the uninterrupted run (seeds {sorted(got)} vs {sorted(want)}) "
        f"or leftovers on disk ({leftovers})"
    )
    _report("collection", points, tried, passed, notes, ok and not leftovers, differs)


# --------------------------------------------------------------------------------------------- evaluation
_VOLATILE = {"timings", "wall_s", "cpu_s", "policy_time_s", "records"}  # time, not outcome


def _eval_cmd(ckpt: Path, out: Path, n: int) -> list[str]:
    return [
        *CLI,
        "eval",
        "--task",
        "LiftBarrier-rf",
        "--ckpt",
        str(ckpt),
        "--episodes",
        str(n),
        "--max-steps",
        "10",
        "--record",
        "all",
        "--out",
        str(out),
        "--device",
        "cpu",
        "--no-progress",
    ]


def _eval_rows(out: Path) -> dict[int, dict]:
    rows = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines() if x.strip()]
    by_seed = {}
    for r in rows:
        assert r["seed"] not in by_seed, f"seed {r['seed']} evaluated twice"
        by_seed[r["seed"]] = {k: v for k, v in r.items() if k not in _VOLATILE}
    return by_seed


def _record_arrays(out: Path) -> dict[str, dict]:
    import numpy as np

    res = {}
    for p in sorted((out / "records").glob("*.npz")):
        with np.load(p) as z:
            res[p.name] = {k: z[k] for k in z.files if k != "__header__" and "latency" not in k}
    return res


@pytest.mark.slow
def test_evaluation_survives_sigkill_same_episodes(tmp_path: Path) -> None:
    import numpy as np

    data = synthetic_store(tmp_path / "store").path
    torch.set_num_threads(1)
    ckpt = tiny_dp(data, tmp_path / "policy").run_dir
    n = 3
    ref = tmp_path / "ref"
    run_ok(_eval_cmd(ckpt, ref, n))
    want_rows, want_recs = _eval_rows(ref), _record_arrays(ref)
    assert len(want_rows) == n

    out = tmp_path / "killed"
    rng = random.Random(11)
    delay = rng.uniform(0.5, 3.0)
    arm: dict = {}
    after_first_row = after(lambda: count_lines(out / "episodes.jsonl") >= 1, delay, arm)

    def npz_count(el: float) -> bool:
        return (
            len(list((out / "records").glob("*.npz"))) > count_lines(out / "episodes.jsonl")
            if (out / "records").is_dir()
            else False
        )

    points = [
        ("the instant a record file is written, before its episode row", npz_count),
        ("the instant an episode row is appended", lambda el: count_lines(out / "episodes.jsonl") >= 1),
        (f"seeded random: {delay:.2f} s after an episode row (inside the next episode)", after_first_row),
    ]

    def check() -> None:
        rows = _eval_rows(out) if (out / "episodes.jsonl").exists() else {}
        for seed, r in rows.items():  # every row already written is final and equals the reference
            assert r == want_rows[seed], f"seed {seed}: {r} != {want_rows[seed]}"

    tried, passed, notes = kill_at_points(_eval_cmd(ckpt, out, n), points, check, arm, timeout=300)
    run_ok(_eval_cmd(ckpt, out, n))
    got_rows, got_recs = _eval_rows(out), _record_arrays(out)
    same_rows = got_rows == want_rows
    same_recs = got_recs.keys() == want_recs.keys() and all(
        got_recs[f].keys() == want_recs[f].keys()
        and all(np.array_equal(got_recs[f][k], want_recs[f][k]) for k in want_recs[f])
        for f in want_recs
    )
    results = json.loads((out / "results.json").read_text())
    diff = [
        f
        for f in want_recs
        if f in got_recs and not all(np.array_equal(got_recs[f][k], want_recs[f].get(k)) for k in got_recs[f])
    ]
    differs = f"differs from the uninterrupted run: rows {same_rows}, records {same_recs} {diff}"
    _report(
        "evaluation",
        points,
        tried,
        passed,
        notes,
        same_rows and same_recs and results["episodes"] == n,
        differs,
    )


# ------------------------------------------------------------------------------------ reconstructor training
def _recon_cmd(scenes: Path, out: Path, steps: int) -> list[str]:
    return [
        *CLI,
        "train-recon",
        "pretrain",
        "--scenes",
        str(scenes),
        "--preset",
        "tiny",
        "--steps",
        str(steps),
        "--ckpt-every",
        "2",
        "--out",
        str(out),
        "--device",
        "cpu",
        "--no-progress",
        "--threads",
        "1",
    ]


def _recon_latest(run: Path) -> str:
    try:
        return (run / "latest").read_text().strip()
    except OSError:
        return ""


def _recon_final(run: Path, steps: int) -> dict:
    st = torch.load(run / f"step_{steps:07d}.ckpt" / "state.pt", weights_only=False)
    metrics = [
        (json.loads(x)["step"], json.loads(x)["loss"])
        for x in (run / "metrics.jsonl").read_text().splitlines()
        if x.strip()
    ]
    return {
        "model": load_file(run / "final.ckpt" / "model.safetensors"),
        "optim": st["optimizer"],
        "sched": st["scheduler"],
        "generator": st["generator"],
        "metrics": metrics,
    }


@pytest.mark.slow
def test_recon_training_survives_sigkill_bit_for_bit(tmp_path: Path) -> None:
    from gaudp.recon.checkpoint import load_checkpoint

    steps, scenes = 8, tmp_path / "scenes"
    ref = tmp_path / "ref"
    run_ok(_recon_cmd(scenes, ref, steps))  # renders the tiny scene set once; later runs find it complete
    want = _recon_final(ref, steps)

    run = tmp_path / "killed"
    metrics = run / "metrics.jsonl"
    rng = random.Random(13)
    k, delay = rng.randint(4, 6), rng.uniform(0.0, 0.8)
    arm: dict = {}
    after_step = after(lambda: count_lines(metrics) >= k, delay, arm)
    points = [
        ("first step logged, before any checkpoint", lambda el: count_lines(metrics) >= 1),
        (
            "right after the step-2 checkpoint is published",
            lambda el: _recon_latest(run) >= "step_0000002.ckpt",
        ),
        (f"seeded random: {delay:.2f} s after step {k}", after_step),
    ]

    def check() -> None:
        if _recon_latest(run):
            load_checkpoint(run, with_state=True)

    tried, passed, notes = kill_at_points(_recon_cmd(scenes, run, steps), points, check, arm, timeout=300)
    run_ok(_recon_cmd(scenes, run, steps))
    got = _recon_final(run, steps)
    same = {key: _same_tree(want[key], got[key]) for key in want}
    differs = f"final state differs from the uninterrupted run: {same}"
    _report("recon_training", points, tried, passed, notes, all(same.values()), differs)
