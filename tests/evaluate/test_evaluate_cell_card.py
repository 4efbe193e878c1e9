"""`gaudp-workbench cell`: one cell's facts from its committed files, read against other cells on the same seeds,
with its cost from the plan's ledger; a cell asked for that is not there is an error naming what is."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from gaudp.errors import BadInputError
from gaudp.evaluate.cell_card import find_cell, seed_ranges
from gaudp.evaluate.cells import find_cells
from workbench.cli import app

TASK = "LiftBarrier-rf"


def _cell(plan_dir, kind, ablation, outcomes, steps_to_success=()):
    """A cell on seeds 1000.. with `outcomes`; the i-th success succeeds at steps_to_success[i]."""
    method = kind if ablation == "none" else f"{kind}/{ablation}"
    folder = plan_dir / TASK / method.replace("/", "-")
    folder.mkdir(parents=True)
    at = iter(steps_to_success)
    rows = [
        {"seed": 1000 + i, "success": ok, "steps": 100, "first_success_step": next(at, 50) if ok else None}
        for i, ok in enumerate(outcomes)
    ]
    (folder / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    k, n = sum(outcomes), len(outcomes)
    result = {
        "task": TASK,
        "policy_kind": kind,
        "ablation": ablation,
        "episodes": n,
        "successes": k,
        "success_rate": k / n,
        "wilson95": [0.25, 0.75],
        "inference_steps": 10,
        "max_steps": 440,
        "parameters": 1234567,
        "train_hours": 1.6,
        "train_steps": 8000,
        "source": "policy",
        "plan": {"name": plan_dir.name, "protocol": "", "method": method},
    }
    (folder / "results.json").write_text(json.dumps(result))
    return folder


def test_seed_ranges_read_as_runs():
    assert seed_ranges([1008, 1000, 1002, 1001, 1005, 1007]) == "1000-1002, 1005, 1007-1008"
    assert seed_ranges([]) == "none"


def test_the_card_pairs_the_cell_on_shared_seeds_and_adds_its_cost(tmp_path):
    # ten seeds. unify solves 1000-1005 (steps 40, 60, 80, 100, 120, 200) and fails 1006-1009; GauDP solves
    # 1000-1001 and 1006: only unify 1002-1005 (4), only GauDP 1006 (1): exact McNemar p = 2 * 6/32 = 0.375.
    # DP solves nothing: only unify 6, p = 2 / 64 = 0.03125.
    plan = tmp_path / "results" / "abl"
    unify = _cell(plan, "gaudp", "unify_coords", [True] * 6 + [False] * 4, (40, 60, 80, 100, 120, 200))
    _cell(plan, "gaudp", "none", [True, True, False, False, False, False, True, False, False, False])
    _cell(plan, "dp", "none", [False] * 10)
    (unify / "reliance.json").write_text(
        json.dumps(
            {
                "inputs_rad": {"Gaussian grids": 0.006, "images": 0.1},
                "ratio": {"Gaussian grids": 0.25, "images": 4.2},
                "noise_rad": 0.024,
                "windows": 16,
                "inference_steps": 10,
            }
        )
    )
    ledger = [
        {
            "id": "train/x",
            "stage": "train",
            "task": TASK,
            "method": "gaudp/unify_coords",
            "wall_s": 9,
            "cpu_s": 9,
        }
        | {"steps": 8000, "core_s": 5400.0, "core_measure": "cpu"},
        {
            "id": "reliance/x",
            "stage": "reliance",
            "task": TASK,
            "method": "gaudp/unify_coords",
            "cpu_s": 12.0,
        },
        {"id": "eval/x", "stage": "eval", "task": TASK, "method": "gaudp/unify_coords", "cpu_s": 900.0}
        | {"episodes": 10},
        {"id": "eval/y", "stage": "eval", "task": TASK, "method": "dp", "cpu_s": 7200.0, "episodes": 10},
        {"id": "eval/x@ddpm100", "stage": "eval", "task": TASK, "method": "gaudp/unify_coords", "cpu_s": 1.0},
    ]
    (plan / "ledger.jsonl").write_text("".join(json.dumps(line) + "\n" for line in ledger))
    res = CliRunner().invoke(
        app, ["cell", "--results", str(tmp_path / "results"), "--task", TASK, "--method", "w/ unify coor."]
    )
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0].startswith(f"{TASK} · w/ unify coor. · abl")
    assert "paper 30 %" in lines[1] and "10 denoising steps" in lines[1] and "step 440" in lines[1]
    assert "fails 4 of 10 seeds: 1006-1009" in res.output
    assert "steps to success: median 90, latest 200 of 440" in res.output
    gaudp = next(line for line in lines if "Against GauDP" in line)
    assert "6 against 3" in gaudp and "solves 4 (1002, 1003, 1004, 1005)" in gaudp and "0.38" in gaudp
    dp = next(line for line in lines if "Against DP" in line)
    assert "6 against 0" in dp and "p = 0.031" in dp
    assert (
        "Gaussian grids 0.0060 rad (0.25× the noise)" in res.output and "1,234,567 parameters" in res.output
    )
    costs = [line.strip() for line in lines if line.strip().startswith("cost")]
    assert costs == [
        "cost in its plan's ledger: train 1.50 core-hours (8,000 steps)",
        "cost in its plan's ledger: eval 0.25 core-hours (10 episodes)",
        "cost in its plan's ledger: reliance 0.2 core-minutes",
    ]  # DP's line and another protocol's evaluation are not the cell's
    assert "its checkpoint trained 8,000 steps in 1.60 h of step time (results.json)" in res.output
    assert (
        lines[-1]
        .strip()
        .startswith(f"replay a seed: `gaudp-workbench serve --results {tmp_path / 'results'}`")
    )
    # DP asked for twice (by default and by name) reads once; a variant without a cell says so
    res = CliRunner().invoke(
        app,
        ["cell", "--results", str(plan), "--task", TASK, "--method", "gaudp/unify_coords"]
        + ["--against", "dp", "--against", "dp3"],
    )
    assert res.exit_code == 0, res.output
    assert res.output.count("Against DP ") == 1 and "against dp3: no cell of it" in res.output


def test_a_cell_not_there_is_an_error_naming_what_is(tmp_path):
    for plan in ("a", "b"):
        _cell(tmp_path / plan, "dp", "none", [True, False])
    _cell(tmp_path / "a", "gaudp", "none", [True, True])
    cells = find_cells(tmp_path)
    assert find_cell(cells, TASK, "GauDP").plan == "a"
    for args, match in (
        ((TASK, "gaudp/nope"), "neither a variant nor a row label; variants: dp, "),
        (("PlaceFood-rf", "dp"), "no cell of task 'PlaceFood-rf' here; tasks with cells: LiftBarrier-rf"),
        ((TASK, "dp3"), r"no dp3 cell of LiftBarrier-rf .*its cells: dp \(a\), dp \(b\), gaudp \(a\)"),
        ((TASK, "DP"), r"several plans \(a, b\): pick one with --plan"),
    ):
        with pytest.raises(BadInputError, match=match):
            find_cell(cells, *args)
    assert find_cell(cells, TASK, "dp", plan="b").plan == "b"
    res = CliRunner().invoke(
        app, ["cell", "--results", str(tmp_path / "gone"), "--task", TASK, "--method", "dp"]
    )
    assert res.exit_code != 0 and "--results" in res.output and "gone: not a folder" in res.output
