"""Evaluated cells read from the committed results, the checkpoint rule for a cell, and the replay protocol and
cache key. Expected numbers are the committed results' own, as the README quotes them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from gaudp.errors import BadInputError
from gaudp.evaluate.cells import find_cells
from gaudp.evaluate.replay import Protocol, replay_key
from gaudp.evaluate.resolve import resolve_cell_checkpoint
from tests.helpers.paths import ROOT

LB_FRAMES = ROOT / "results" / "cpu-lb-frames"
DP = ROOT / "checkpoints" / "dp_LiftBarrier-rf_cpu"
GAUDP = ROOT / "checkpoints" / "gaudp_LiftBarrier-rf_cpu"
RUN = Path("runs") / "gaudp" / "checkpoints" / "step_00008000"


def test_cells_of_the_committed_lb_frames_plan():
    cells = find_cells(LB_FRAMES)
    rows = [(c.name, c.successes, c.episodes, c.paper) for c in cells]
    assert (
        rows
        == [  # the paper's method order (DP before GauDP, ablations last), each protocol after the main one
            ("LiftBarrier-rf/dp", 84, 100, 9),
            ("LiftBarrier-rf/dp@ddpm100", 36, 50, 9),
            ("LiftBarrier-rf/gaudp", 94, 100, 72),
            ("LiftBarrier-rf/gaudp@ddpm100", 47, 50, 72),
            ("LiftBarrier-rf/gaudp-unify_coords", 98, 100, 30),
        ]
    )
    gaudp = cells[2]
    assert gaudp.row_label == "GauDP · 94/100 [88–97%] · paper 72%"
    assert gaudp.summary() == "94/100 = 94.0 % [87.5, 97.2]"
    assert [e.seed for e in gaudp.logged[:7]] == [1012, 1029, 1031, 1040, 1041, 1046, 1000]  # failures first
    assert all(not e.success and e.steps == 500 for e in gaudp.logged[:6])
    first = gaudp.episode(1000)
    assert (first.success, first.steps, first.first_success_step) == (True, 83, 82)
    assert first.label == "✓ seed 1000 · success at step 82 · 83 steps"
    assert gaudp.episode(999) is None


def test_a_cell_is_paired_seed_by_seed_with_gaudp_and_gaudp_with_dp():
    """On the committed cpu-lb-frames cells (seeds read from their episodes.jsonl by hand): GauDP solves 13
    seeds DP fails and DP 3 that GauDP fails, exact McNemar p = 2 x P(X <= 3 | 16, 1/2) = 2 x 697 / 2^16;
    unify coords solves four seeds GauDP fails and fails none GauDP solves. The DDPM-100 cells pair with each
    other, not with the DDPM-10 ones."""
    from gaudp.evaluate.cells import pairing

    cells = {c.name: c for c in find_cells(LB_FRAMES)}
    g = pairing(cells["LiftBarrier-rf/gaudp"], list(cells.values()))
    assert g.other is cells["LiftBarrier-rf/dp"] and (g.outcomes.seeds, g.outcomes.a, g.outcomes.b) == (
        100,
        94,
        84,
    )
    assert g.only_this == (1008, 1023, 1024, 1027, 1034, 1036, 1038, 1047, 1057, 1062, 1069, 1088, 1094)
    assert g.only_other == (1012, 1029, 1040)
    assert g.outcomes.p_value == pytest.approx(2 * 697 / 2**16)
    assert "only DP 3 (1012, 1029, 1040); exact McNemar p = 0.021." in g.markdown()
    u = pairing(cells["LiftBarrier-rf/gaudp-unify_coords"], list(cells.values()))
    assert (
        u.other is cells["LiftBarrier-rf/gaudp"]
        and u.only_this == (1012, 1029, 1031, 1046)
        and u.only_other == ()
    )
    d = pairing(cells["LiftBarrier-rf/dp@ddpm100"], list(cells.values()))
    assert d.other is cells["LiftBarrier-rf/gaudp@ddpm100"] and d.only_this == (1044,)
    assert (
        pairing(cells["LiftBarrier-rf/gaudp"], [cells["LiftBarrier-rf/gaudp"]]) is None
    )  # nothing to pair with


def _repo(tmp_path: Path, plan_entry: str | None = None) -> Path:
    """A repository with the shipped DP and GauDP exports' meta.json (enough to be found), one plan; the GauDP
    export names RUN (which does not exist) as the run it was exported from."""
    for src in (DP, GAUDP):
        meta = json.loads((src / "meta.json").read_text())
        if src == GAUDP:
            meta["exported"]["from"] = str(tmp_path / RUN)
        (tmp_path / "checkpoints" / src.name).mkdir(parents=True)
        (tmp_path / "checkpoints" / src.name / "meta.json").write_text(json.dumps(meta))
    (tmp_path / "plans").mkdir()
    table = f'[checkpoints]\n"LiftBarrier-rf/gaudp" = "{plan_entry}"\n' if plan_entry else ""
    (tmp_path / "plans" / "p.toml").write_text(f'name = "p"\n{table}')
    return tmp_path


def _result(kind: str, ckpt: str | None, plan: str = "p") -> dict:
    return {
        "task": "LiftBarrier-rf",
        "policy_kind": kind,
        "ablation": "none",
        "ckpt": ckpt,
        "plan": {"name": plan, "method": kind, "preset": "cpu"},
    }


def test_checkpoint_rule_recorded_then_this_repository_then_plan_then_shipped(tmp_path):
    root = _repo(tmp_path, plan_entry="checkpoints/gaudp_LiftBarrier-rf_cpu")
    cell = root / "results" / "p" / "LiftBarrier-rf" / "dp"
    relative = resolve_cell_checkpoint(_result("dp", "checkpoints/dp_LiftBarrier-rf_cpu"), cell, root)
    assert (relative.rule, relative.path) == ("recorded", root / "checkpoints" / "dp_LiftBarrier-rf_cpu")
    assert relative.evaluated and not relative.export_of_evaluated
    absolute = resolve_cell_checkpoint(
        _result("dp", str(root / "checkpoints" / "dp_LiftBarrier-rf_cpu")), cell, root
    )
    assert absolute.rule == "recorded"
    moved = resolve_cell_checkpoint(
        _result("dp", "/elsewhere/clone/checkpoints/dp_LiftBarrier-rf_cpu"), cell, root
    )
    assert (moved.rule, moved.path.name) == ("recorded, under this repository", "dp_LiftBarrier-rf_cpu")
    assert "found in this repository" in moved.describe(root)

    by_plan = resolve_cell_checkpoint(_result("gaudp", str(root / RUN)), cell, root)  # the run is not here
    assert (by_plan.rule, by_plan.path.name) == ("plan", "gaudp_LiftBarrier-rf_cpu")
    assert by_plan.export_of_evaluated and not by_plan.evaluated
    assert "the float16 export of the evaluated run" in by_plan.describe(root)
    other_run = resolve_cell_checkpoint(_result("gaudp", str(root / "runs" / "other" / "step_1")), cell, root)
    assert other_run.rule == "plan" and not other_run.export_of_evaluated

    shipped = resolve_cell_checkpoint(_result("dp", "/nowhere/run/step_1"), cell, root)
    assert (shipped.rule, shipped.path.name) == ("shipped", "dp_LiftBarrier-rf_cpu")
    assert not shipped.export_of_evaluated and "not the evaluated checkpoint" in shipped.describe(root)


def test_checkpoint_rule_skips_another_tasks_policy_and_says_when_nothing_fits(tmp_path):
    root = _repo(tmp_path, plan_entry="checkpoints/dp_LiftBarrier-rf_cpu")  # a DP where the GauDP should be
    cell = root / "results" / "p" / "LiftBarrier-rf" / "gaudp"
    skipped = resolve_cell_checkpoint(_result("gaudp", "/nowhere/run/step_1"), cell, root)
    assert (skipped.rule, skipped.path.name) == ("shipped", "gaudp_LiftBarrier-rf_cpu")
    other = {**_result("gaudp", "/nowhere/run/step_1"), "task": "PlaceFood-rf"}
    with pytest.raises(
        BadInputError, match=r"results\.json: its checkpoint '/nowhere/run/step_1' is not on this"
    ):
        resolve_cell_checkpoint(other, cell, root)


def test_a_stand_in_that_is_another_policy_is_refused_with_the_reason(tmp_path):
    """The shipped export stands in for a missing run of the same recipe, never for a policy trained for
    another number of steps or with a probe's config overrides: its episodes would be another policy's."""
    root = _repo(tmp_path)
    cell = root / "results" / "p" / "LiftBarrier-rf" / "gaudp"
    short = {**_result("gaudp", "/nowhere/run/step_1500"), "train_step": 1500}
    with pytest.raises(
        BadInputError, match=r"gaudp_LiftBarrier-rf_cpu was trained 8000 steps, the evaluated policy 1500"
    ):
        resolve_cell_checkpoint(short, cell, root)
    probe = {**_result("gaudp", "/nowhere/run/step_8000"), "train_step": 8000}
    probe["plan"]["train_set"] = {"image_dropout": 0.3}
    with pytest.raises(
        BadInputError, match=r"trained with image_dropout=0.3, which .*gaudp_LiftBarrier-rf_cpu was not"
    ):
        resolve_cell_checkpoint(probe, cell, root)
    same = {**_result("gaudp", "/nowhere/run/step_8000"), "train_step": 8000}
    assert resolve_cell_checkpoint(same, cell, root).rule == "shipped"  # the same recipe: it stands in
    own = {**probe, "ckpt": str(tmp_path / RUN)}  # the export of the evaluated run itself replays it
    assert resolve_cell_checkpoint(own, cell, root).export_of_evaluated


def test_the_committed_gaudp_cell_names_the_export_it_replays_with():
    cell = next(c for c in find_cells(LB_FRAMES) if c.name == "LiftBarrier-rf/gaudp")
    if Path(cell.result["ckpt"]).exists():
        pytest.skip("the evaluated run's own checkpoint is on this machine")
    ck = resolve_cell_checkpoint(cell.result, cell.folder)
    assert ck.path == GAUDP.resolve() and ck.rule == "plan" and ck.export_of_evaluated


def test_protocol_is_what_the_eval_recorded():
    cells = {c.name: c for c in find_cells(LB_FRAMES)}
    dp = Protocol.of_result(cells["LiftBarrier-rf/dp"].result)
    assert dp == Protocol(
        "LiftBarrier-rf",
        inference_steps=10,
        max_steps=None,
        profile="fast",
        success_check="step",
        recon_dtype="auto",
        robustness=(),
        device="cpu",
        threads=1,
    )
    gaudp = Protocol.of_result(cells["LiftBarrier-rf/gaudp@ddpm100"].result)
    assert (gaudp.inference_steps, gaudp.recon_dtype) == (100, "float32")
    assert gaudp.describe() == (
        "100 denoising steps, the task's step limit, profile fast, success checked every "
        "step, reconstructor float32, cpu"
    )


def test_replay_key_follows_checkpoint_bytes_seed_and_protocol(tmp_path):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    shutil.copy(DP / "meta.json", ckpt / "meta.json")
    (ckpt / "model.safetensors").write_bytes(b"weights v1")
    p = Protocol("LiftBarrier-rf", inference_steps=10)
    key = replay_key(ckpt, 1012, p)
    assert key == replay_key(ckpt, 1012, Protocol("LiftBarrier-rf", inference_steps=10))
    others = {
        replay_key(ckpt, 1013, p),
        replay_key(ckpt, 1012, Protocol("LiftBarrier-rf", inference_steps=100)),
        replay_key(ckpt, 1012, p, depth=True),
    }
    (ckpt / "model.safetensors").write_bytes(b"weights v2")
    others.add(replay_key(ckpt, 1012, p))
    assert key not in others and len(others) == 4


def test_every_protocol_of_a_cell_reads_the_reliance_measured_on_its_policy(tmp_path):
    """The runner measures reliance once per trained policy, in the main protocol's folder; a second protocol's
    cell (gaudp@ddpm100) shows the same numbers, and a cell with none measured shows none."""
    from gaudp.evaluate.reliance import reliance_line

    shutil.copytree(LB_FRAMES, tmp_path / "cpu-lb-frames")
    measured = json.loads(
        (ROOT / "results" / "cpu-main" / "LiftBarrier-rf" / "gaudp" / "reliance.json").read_text()
    )
    (tmp_path / "cpu-lb-frames" / "LiftBarrier-rf" / "gaudp" / "reliance.json").write_text(
        json.dumps(measured)
    )
    cells = {c.name: c for c in find_cells(tmp_path / "cpu-lb-frames")}
    assert cells["LiftBarrier-rf/gaudp"].reliance == measured
    assert cells["LiftBarrier-rf/gaudp@ddpm100"].reliance == measured
    assert cells["LiftBarrier-rf/dp"].reliance is None
    line = reliance_line(measured)  # the committed LiftBarrier-rf GauDP numbers, as the README quotes them
    assert (
        "Gaussian grids 0.0015 rad (0.33× the noise)" in line and "images 0.0768 rad (17× the noise)" in line
    )
    assert "two noise seeds 0.0045 rad; 16 windows" in line
