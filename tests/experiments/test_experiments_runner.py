"""The experiment runner: plans are validated by name, the job graph is the plan's, and a runner killed
mid-plan finishes the same cells on a rerun without touching the finished ones (real commands, tiny preset)."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gaudp.errors import BadInputError
from gaudp.experiments.jobs import build_jobs
from gaudp.experiments.markers import marker_path
from gaudp.experiments.plan import load_plan
from gaudp.experiments.runner import Runner
from tests.helpers.paths import ROOT

TINY_PLAN = """
name = "tiny-two-cells"
preset = "tiny"
tasks = ["LiftBarrier-rf"]
methods = ["dp", "gaudp"]
[collect]
episodes = 1
[recon]
init = "{recon}"
steps = 0
[eval]
episodes = 2
seed_start = 1000
max_steps = 12
"""


def _write_plan(tmp_path: Path, text: str = TINY_PLAN) -> Path:
    p = tmp_path / "plan.toml"
    p.write_text(text.replace("{recon}", str(ROOT / "checkpoints" / "recon_slim_cpu")))
    return p


def test_shipped_plans_load_and_span_their_cells():
    plan = load_plan(ROOT / "plans" / "cpu-main.toml")
    assert len(plan.cells) == 36 and plan.eval[0].episodes == 100  # six tasks x the main table's six rows
    jobs = build_jobs(plan, "/w")
    assert sum(j.stage == "eval" for j in jobs.values()) == 36
    assert sum(jid.startswith("collect/") for jid in jobs) == 6
    # every task's reconstructor is scored beside the pretrained one on fresh-seed episodes of its own
    cmp = jobs["recon-compare/PlaceFood-rf"]
    assert cmp.deps == ["collect-heldout/PlaceFood-rf", "recon/PlaceFood-rf"]
    assert cmp.argv[cmp.argv.index("--b") + 1].endswith("recon/PlaceFood-rf/final.ckpt")
    held = jobs["collect-heldout/PlaceFood-rf"].argv
    assert held[held.index("--seed-start") + 1] == "5000"
    lb = jobs["recon-compare/LiftBarrier-rf"].argv
    assert lb[lb.index("--b") + 1] == "checkpoints/recon_slim_cpu"
    # GauDP waits for its task's reconstructor; DP and the Dense Policies do not
    assert "recon/PlaceFood-rf" in jobs["train/PlaceFood-rf/gaudp"].deps
    for method in ("dp", "dense2d", "dense3d"):
        assert not any(d.startswith("recon/") for d in jobs[f"train/PlaceFood-rf/{method}"].deps)
    assert jobs["train/PlaceFood-rf/dense3d"].argv[:3] == ["train", "--policy", "dense3d"]
    for method in ("dp3", "dense2d", "dense3d"):  # DP3 keeps its own DDIM steps; a dense policy has none
        assert "--inference-steps" not in jobs[f"eval/PlaceFood-rf/{method}"].argv


def test_cells_with_fixed_checkpoints_need_no_store(tmp_path):
    """cpu-lb-frames evaluates shipped checkpoints only: a fresh work directory queues evals and nothing else,
    and the cells committed under results/ with the same protocol are done."""
    runner = Runner(load_plan(ROOT / "plans" / "cpu-lb-frames.toml"), tmp_path / "w", ROOT / "results")
    assert {s.job.stage for s in runner.states.values()} == {"eval"}
    assert len(runner.states) == 5  # DDPM-100 measures GauDP and DP only
    assert "eval/LiftBarrier-rf/gaudp/unify_coords@ddpm100" not in runner.states
    committed = {jid for jid, s in runner.states.items() if s.published}
    assert {"eval/LiftBarrier-rf/gaudp", "eval/LiftBarrier-rf/dp"} <= committed


@pytest.mark.parametrize(
    "old,new,names",
    [
        ('methods = ["dp", "gaudp"]', 'methods = ["dp", "gaudp/world"]', "gaudp/world"),
        ('preset = "tiny"', 'preset = "tiny"\nbogus = 1', "bogus"),
        ('tasks = ["LiftBarrier-rf"]', 'tasks = ["NoSuchTask-rf"]', "NoSuchTask-rf"),
        ('preset = "tiny"', 'preset = "huge"', "huge"),
        ("max_steps = 12", 'max_steps = 12\nmethods = ["dp3"]', "dp3"),
        ("max_steps = 12", 'max_steps = 12\nname = "p"\nrobustness = ["fog"]', "fog"),
        ("max_steps = 12", 'max_steps = 12\nrobustness = ["lighting"]', "needs a name"),
        ("steps = 0", 'steps = 0\ncheckpoints = { "PlaceFood-rf" = "x" }', "PlaceFood-rf"),
        ("max_steps = 12", "max_steps = 12\nstep_cap = 4", "not both"),
        ("max_steps = 12", "step_cap = 0.5", "step_cap"),
        ("steps = 0", 'steps = 0\ncompare_to = "x"\nheldout_seed_start = 995', "heldout_seed_start"),
        ("max_steps = 12", "max_steps = 12\ninference_steps = { gauDP = 10 }", r"\['gauDP'\] are not policy"),
        ("max_steps = 12", "max_steps = 12\ninference_steps = { dp = 0 }", "whole numbers >= 1"),
        (
            "max_steps = 12",
            "max_steps = 12\ninference_steps = { dp = true }",
            "dp = True: expected a whole number",
        ),
    ],
)
def test_bad_plans_name_the_field(tmp_path, old, new, names):
    with pytest.raises(BadInputError, match=names):
        load_plan(_write_plan(tmp_path, TINY_PLAN.replace(old, new)))


def test_robustness_plan_perturbs_its_own_cells():
    """The shipped robustness plan evaluates shipped checkpoints under lighting + distractors, in cells of
    their own (method@perturbed), and records the perturbations in the protocol a result must match."""
    plan = load_plan(ROOT / "plans" / "cpu-robustness.toml")
    jobs = build_jobs(plan, "/w")
    evals = {jid for jid, j in jobs.items() if j.stage == "eval"}
    assert evals == {
        f"eval/LiftBarrier-rf/{m}@{p}" for m in ("gaudp", "dp", "dp3") for p in ("perturbed", "lighting")
    }
    assert jobs["eval/LiftBarrier-rf/dp3@lighting"].protocol["robustness"] == ["lighting"]
    # DP's and GauDP's lighting cells sample as their perturbed ones do (DDPM-10); DP3 keeps its own DDIM-10
    assert jobs["eval/LiftBarrier-rf/gaudp@lighting"].protocol == {
        **jobs["eval/LiftBarrier-rf/gaudp@perturbed"].protocol,
        "robustness": ["lighting"],
    }
    j = jobs["eval/LiftBarrier-rf/dp3@perturbed"]
    i = j.argv.index("--robustness")
    assert j.argv[i : i + 4] == ["--robustness", "lighting", "--robustness", "distractors"]
    assert j.protocol["robustness"] == ["lighting", "distractors"]
    assert Path(j.out).name == "dp3@perturbed"
    for m in plan.methods:
        assert (ROOT / plan.checkpoints[f"LiftBarrier-rf/{m}"] / "meta.json").exists()


def test_ablation_plan_reuses_cpu_mains_stores_and_reconstructors():
    """cpu-ablations works in cpu-main's work directory, with word-for-word the same collect and recon jobs,
    so its ablations train on the demos and reconstructors cpu-main's GauDP trained on: a task's shipped
    reconstructor stands in only where it is a float16 export of that task's recon job (int8 ones do not)."""
    main, abl = load_plan(ROOT / "plans" / "cpu-main.toml"), load_plan(ROOT / "plans" / "cpu-ablations.toml")
    assert abl.workdir_name == main.workdir_name == "cpu-main" and len(abl.cells) == 30
    mj, aj = build_jobs(main, "/w"), build_jobs(abl, "/w")
    shared = [jid for jid in aj if jid.startswith(("collect/", "recon/"))]
    assert all(aj[j].argv == mj[j].argv for j in shared)
    assert sorted(j for j in shared if j.startswith("recon/")) == [
        f"recon/{t}" for t in sorted(("CameraAlignment-rf", "ThreeRobotsStackCube-rf", "TakePhoto-rf"))
    ]
    for task in abl.tasks:
        job = aj[f"train/{task}/gaudp/no_prefuse"]
        recon = job.argv[job.argv.index("--recon") + 1]
        if task == "LiftBarrier-rf":
            assert recon == main.recon.init == "checkpoints/recon_slim_cpu"
        elif f"recon/{task}" in job.deps:
            assert recon == str(Path(mj[f"recon/{task}"].out) / "final.ckpt")
        else:
            meta = json.loads((ROOT / recon / "config.json").read_text())
            assert meta["exported"]["dtype"] == "float16" and meta["init"] == main.recon.init
            # exported from the final checkpoint of cpu-main's recon job for this task
            assert Path(meta["exported"]["from"]).parts[-3:] == ("recon", task, "final.ckpt")
    assert "train/LiftBarrier-rf/gaudp/unify_coords" not in aj  # shipped
    assert {aj[j].protocol["episodes"] for j in aj if j.startswith("eval/")} == {50}


def test_a_step_capped_protocol_accepts_its_own_results_and_uncapped_ones(tmp_path, capsys):
    """A capped eval job passes the cap and the plan's store (what the cap is a multiple of); a committed
    result stands for it when it ran under the same cap or to the task's own limit, not under another cap or
    a fixed step limit."""
    plan = load_plan(_write_plan(tmp_path, TINY_PLAN.replace("max_steps = 12", "step_cap = 4")))
    job = build_jobs(plan, tmp_path / "w")["eval/LiftBarrier-rf/dp"]
    assert job.argv[job.argv.index("--step-cap") + 1] == "4.0"
    assert job.argv[job.argv.index("--train-data") + 1] == str(tmp_path / "w" / "data" / "LiftBarrier-rf")
    res = tmp_path / "results" / plan.name / "LiftBarrier-rf" / "dp"
    res.mkdir(parents=True)
    (res / "episodes.jsonl").write_text("")
    base = {"task": "LiftBarrier-rf", "episodes": 2, "seed_start": 1000}
    base["parameters"] = job.protocol["parameters"]  # the recipe's policy (test below)
    for fields, done in (
        ({"step_cap": 4.0, "max_steps": 440}, True),
        ({"step_cap": None, "max_steps": None}, True),
        ({"step_cap": 3.0, "max_steps": 330}, False),
        ({"max_steps": 440}, False),
    ):
        (res / "results.json").write_text(json.dumps(base | fields))
        state = Runner(plan, tmp_path / "w", tmp_path / "results").states["eval/LiftBarrier-rf/dp"]
        assert (state.status == "done") is done, fields
    # with the store here (longest demo 3 steps: a 12-step cap), an uncapped cell that succeeded at or past
    # the cap is said to keep its uncapped rate; one whose successes all came before it is not
    from tests.helpers.store import synthetic_store

    synthetic_store(tmp_path / "w" / "data" / "LiftBarrier-rf", T=3, episodes=1)
    (res / "results.json").write_text(json.dumps(base | {"step_cap": None, "max_steps": None}))
    for step, warned in ((12, True), (11, False)):
        row = {"seed": 1000, "success": True, "first_success_step": step}
        (res / "episodes.jsonl").write_text(json.dumps(row) + "\n")
        Runner(plan, tmp_path / "w", tmp_path / "results")
        assert ("at or after the 12-step cap" in capsys.readouterr().err) is warned


def _marked_dp_cell(tmp_path: Path, plan, workdir: Path, train, ev) -> tuple[Path, dict]:
    """The tiny plan's DP cell marked done (training and evaluation) with empty output folders, and its
    committed results folder: what a rerun after an edited plan finds. Returns that folder and the
    results.json fields of the plan's protocol."""
    res = tmp_path / "results" / plan.name / "LiftBarrier-rf" / "dp"
    res.mkdir(parents=True)
    (res / "episodes.jsonl").write_text("")
    base = {"task": "LiftBarrier-rf", "episodes": 2, "seed_start": 1000, "max_steps": 12}
    for jid in (train.id, ev.id):
        marker_path(workdir, jid).parent.mkdir(parents=True, exist_ok=True)
        marker_path(workdir, jid).write_text(json.dumps({"id": jid, "wall_s": 1.0, "cpu_s": 1.0}))
    Path(train.out).mkdir(parents=True)
    Path(ev.out).mkdir(parents=True)
    return res, base | {"parameters": train.protocol["parameters"]}


def test_a_run_or_result_of_another_architecture_is_not_the_cells(tmp_path, capsys):
    """A trained cell's jobs carry the recipe's parameter count: a committed result, a finished evaluation
    or a finished training with another count (trained before the recipe changed) is not done, and the
    warning names the folder to move aside; one with the recipe's count is done."""
    plan, workdir = load_plan(_write_plan(tmp_path)), tmp_path / "w"
    jobs = build_jobs(plan, workdir)
    train, ev = jobs["train/LiftBarrier-rf/dp"], jobs["eval/LiftBarrier-rf/dp"]
    n = train.protocol["parameters"]
    assert n == ev.protocol["parameters"] and n > 1000
    assert jobs["train/LiftBarrier-rf/gaudp"].protocol["parameters"] > n  # GauDP's prefuse conv
    res, base = _marked_dp_cell(tmp_path, plan, workdir, train, ev)
    for count, done in ((n + 8, False), (n, True)):
        (res / "results.json").write_text(json.dumps(base | {"parameters": count}))
        (Path(ev.out) / "results.json").write_text(json.dumps(base | {"parameters": count}))
        (Path(train.out) / "summary.json").write_text(json.dumps({"trainable_parameters": count}))
        states = Runner(plan, workdir, tmp_path / "results").states
        err = capsys.readouterr().err
        assert (states[train.id].status == "done") is done
        assert (states[ev.id].status == "done") is done
        assert (f"move {train.out} aside" in err) is not done
        assert (f"move {ev.out} aside" in err) is not done
    # the marker gone, the committed result alone is this cell's
    marker_path(workdir, ev.id).unlink()
    assert Runner(plan, workdir, tmp_path / "results").states[ev.id].published


def test_a_training_of_another_step_count_is_not_the_cells(tmp_path, capsys):
    """A plan whose training steps changed since its cell ran: a finished training of fewer steps runs again
    (it resumes to the plan's), one of more is moved aside, and an evaluation or a committed result of a
    policy trained for another number of steps is not the cell's."""
    plan, workdir = load_plan(_write_plan(tmp_path, TINY_PLAN + "[train]\nsteps = 6\n")), tmp_path / "w"
    jobs = build_jobs(plan, workdir)
    train, ev = jobs["train/LiftBarrier-rf/dp"], jobs["eval/LiftBarrier-rf/dp"]
    assert train.steps == ev.steps == 6
    # without [train] steps the preset's: tiny trains 8
    assert build_jobs(load_plan(_write_plan(tmp_path)), workdir)["train/LiftBarrier-rf/dp"].steps == 8
    res, base = _marked_dp_cell(tmp_path, plan, workdir, train, ev)
    count = base["parameters"]
    for trained, said in ((4, "it resumes to them"), (8, f"move {train.out} aside"), (6, None)):
        (Path(train.out) / "summary.json").write_text(
            json.dumps({"trainable_parameters": count, "step": trained})
        )
        for folder in (res, Path(ev.out)):
            (folder / "results.json").write_text(json.dumps(base | {"train_step": trained}))
        states = Runner(plan, workdir, tmp_path / "results").states
        err = capsys.readouterr().err
        assert (states[train.id].status == "done") is (said is None), trained
        assert (states[ev.id].status == "done") is (said is None), trained
        if said is not None:
            assert f"trained {trained:,} steps, the plan's recipe 6" in err and said in err
            assert f"move {ev.out} aside" in err
    # the markers gone, the committed result stands only for the plan's step count
    for jid in (train.id, ev.id):
        marker_path(workdir, jid).unlink()
    assert Runner(plan, workdir, tmp_path / "results").states[ev.id].published
    (res / "results.json").write_text(json.dumps(base | {"train_step": 8}))
    assert not Runner(plan, workdir, tmp_path / "results").states[ev.id].published


def test_a_training_of_another_optimisation_recipe_is_not_the_cells(tmp_path, capsys):
    """A plan whose batch size changed since its cell ran: the finished training (its config.json), the
    evaluation of its policy and the committed result (their train_recipe) are not the cell's, and the
    warning names the field and the folder to move aside. A result that records no recipe stands."""
    plan, workdir = load_plan(_write_plan(tmp_path, TINY_PLAN + "[train]\nbatch_size = 2\n")), tmp_path / "w"
    jobs = build_jobs(plan, workdir)
    train, ev = jobs["train/LiftBarrier-rf/dp"], jobs["eval/LiftBarrier-rf/dp"]
    assert train.train_recipe == ev.train_recipe and train.train_recipe["batch_size"] == 2
    assert "steps" not in train.train_recipe  # the step count has its own rule
    res, base = _marked_dp_cell(tmp_path, plan, workdir, train, ev)
    count = base["parameters"]
    (Path(train.out) / "summary.json").write_text(json.dumps({"trainable_parameters": count}))
    for batch, done in ((4, False), (2, True)):
        recipe = {**train.train_recipe, "batch_size": batch}
        (Path(train.out) / "config.json").write_text(json.dumps({"train": {**recipe, "steps": 8}}))
        for folder in (res, Path(ev.out)):
            (folder / "results.json").write_text(json.dumps(base | {"train_recipe": recipe}))
        states = Runner(plan, workdir, tmp_path / "results").states
        err = capsys.readouterr().err
        assert (states[train.id].status == "done") is done, batch
        assert (states[ev.id].status == "done") is done, batch
        assert ("train.batch_size is 4, the plan's 2" in err) is not done
        assert (f"move {train.out} aside" in err and f"move {ev.out} aside" in err) is not done
    # the markers gone, the committed result stands for its own recipe, or when it records none
    for jid in (train.id, ev.id):
        marker_path(workdir, jid).unlink()
    assert Runner(plan, workdir, tmp_path / "results").states[ev.id].published
    (res / "results.json").write_text(json.dumps(base | {"train_recipe": {**train.train_recipe, "lr": 0.5}}))
    assert not Runner(plan, workdir, tmp_path / "results").states[ev.id].published
    (res / "results.json").write_text(json.dumps(base))
    assert Runner(plan, workdir, tmp_path / "results").states[ev.id].published


def test_an_export_marked_done_in_another_checkout_is_redone(tmp_path):
    """Exports are written into the checkout, markers into the work directory: a marker whose export folder
    is missing here (a fresh clone beside an old work directory) does not count, one with the folder does."""
    ck = tmp_path / "ck"
    text = TINY_PLAN + f'[export]\nmethods = ["gaudp"]\nout = "{ck}"\n'
    plan, workdir = load_plan(_write_plan(tmp_path, text)), tmp_path / "w"
    for jid in ("export-recon/LiftBarrier-rf", "export/LiftBarrier-rf/gaudp"):
        marker_path(workdir, jid).parent.mkdir(parents=True, exist_ok=True)
        marker_path(workdir, jid).write_text(json.dumps({"id": jid, "wall_s": 1.0, "cpu_s": 1.0}))
    states = Runner(plan, workdir, tmp_path / "results").states
    assert states["export-recon/LiftBarrier-rf"].status != "done"
    assert states["export/LiftBarrier-rf/gaudp"].status != "done"
    for name, desc in (
        ("recon_LiftBarrier-rf_tiny", "config.json"),
        ("gaudp_LiftBarrier-rf_tiny", "meta.json"),
    ):
        (ck / name).mkdir(parents=True)
        (ck / name / desc).write_text("{}")
        (ck / name / "model.safetensors").write_bytes(b"")
    states = Runner(plan, workdir, tmp_path / "results").states
    assert states["export-recon/LiftBarrier-rf"].status == "done"
    assert states["export/LiftBarrier-rf/gaudp"].status == "done"
    assert states["export-recon/LiftBarrier-rf"].job.argv[-2:] == ["--dtype", "float16"]
    assert states["export/LiftBarrier-rf/gaudp"].job.argv[-4:-2] == ["--dtype", "float16"]
    int8 = load_plan(_write_plan(tmp_path, text + 'recon_storage = "int8"\npolicy_storage = "int8"\n'))
    int8_states = Runner(int8, workdir, tmp_path / "results").states
    assert int8_states["export-recon/LiftBarrier-rf"].job.argv[-1] == "int8"
    assert int8_states["export/LiftBarrier-rf/gaudp"].job.argv[-4:-2] == ["--dtype", "int8"]
    for key in ("recon_storage", "policy_storage"):
        with pytest.raises(BadInputError, match=key):
            load_plan(_write_plan(tmp_path, text + f'{key} = "int4"\n'))
    from gaudp.experiments.plan import STORAGES
    from gaudp.export import DTYPES

    assert set(STORAGES) <= set(DTYPES)  # the plan's restated list, within what export writes


def test_an_only_selection_that_matches_no_job_is_refused(tmp_path):
    """A misspelt --only would select nothing and report "0 failed": it is a one-line error naming it."""
    from tests.helpers.cli import error_of, invoke

    plan = _write_plan(tmp_path)
    args = ["reproduce", str(plan), "--workdir", str(tmp_path / "w"), "--results", str(tmp_path / "r")]
    r = invoke([*args, "--dry-run", "--only", "eval/*/dp", "--only", "eval/LiftBarier-rf/*"])
    assert (
        "--only" in error_of(r) and "'eval/LiftBarier-rf/*'" in error_of(r) and "eval/*/dp'" not in r.output
    )
    ok = invoke([*args, "--dry-run", "--only", "eval/*/dp"])
    assert ok.exit_code == 0 and "eval/LiftBarrier-rf/dp" in ok.output
    assert not (tmp_path / "w").exists()


def test_bad_stage_field_and_overlapping_seeds(tmp_path):
    with pytest.raises(BadInputError, match=r"\[eval\].*episods"):
        load_plan(_write_plan(tmp_path, TINY_PLAN.replace("episodes = 2", "episods = 2")))
    with pytest.raises(BadInputError, match="evaluation seeds"):
        load_plan(_write_plan(tmp_path, TINY_PLAN.replace("seed_start = 1000", "seed_start = 3")))


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("episodes = 2", 'episodes = "2"', r"plan.toml \[eval\] episodes: expected a whole number, got '2'"),
        ("episodes = 2", "episodes = true", r"\[eval\] episodes: expected a whole number, got True"),
        ("seed_start = 1000", "seed_start = 1000.5", r"\[eval\] seed_start: expected a whole number"),
        ('tasks = ["LiftBarrier-rf"]', 'tasks = "LiftBarrier-rf"', r"plan.toml tasks: expected a list"),
        ('tasks = ["LiftBarrier-rf"]', 'tasks = ["LiftBarier-rf"]', r"plan.toml tasks: .*'LiftBarier-rf'"),
        (
            'methods = ["dp", "gaudp"]',
            'methods = ["dp", 3]',
            r"plan.toml methods: entry 3: expected a string",
        ),
        (
            "[collect]\nepisodes = 1",
            "collect = 5",
            r"plan.toml \[collect\]: expected a table of fields, got 5",
        ),
        ("steps = 0", 'steps = 0\nalpha_depth = "x"', r"\[recon\] alpha_depth: expected a number, got 'x'"),
        (
            "max_steps = 12",
            "max_steps = 12\ninference_steps = 10",
            r"\[eval\] inference_steps: expected a table",
        ),
    ],
)
def test_a_plan_value_of_the_wrong_type_is_one_line_naming_the_file_and_field(tmp_path, old, new, message):
    """Every field is checked against its annotation when the file is read: a wrong type is a BadInputError
    naming the plan file and the field, not a TypeError from deep in the runner."""
    assert old in TINY_PLAN
    with pytest.raises(BadInputError, match=message):
        load_plan(_write_plan(tmp_path, TINY_PLAN.replace(old, new)))


def _markers(workdir: Path) -> dict[str, float]:
    return {p.name: p.stat().st_mtime_ns for p in (workdir / "jobs").glob("*.json")}


def _children_of(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return [int(x) for x in out]


def test_a_ready_eval_runs_before_a_ready_training(tmp_path):
    """Finishing a cell comes first: its results are committed before a stop could cost them."""
    plan = load_plan(_write_plan(tmp_path, TINY_PLAN.replace('["dp", "gaudp"]', '["gaudp", "dp"]')))
    runner = Runner(plan, tmp_path / "w", tmp_path / "results")
    for jid in ("collect/LiftBarrier-rf", "train/LiftBarrier-rf/dp"):  # recon steps = 0: the init itself
        runner.states[jid].status = "done"
    plan_order = [
        s.job.id
        for s in runner.states.values()
        if s.job.id in {"train/LiftBarrier-rf/gaudp", "eval/LiftBarrier-rf/dp"}
    ]
    assert plan_order == ["train/LiftBarrier-rf/gaudp", "eval/LiftBarrier-rf/dp"]
    assert [s.job.id for s in runner.ready()] == ["eval/LiftBarrier-rf/dp", "train/LiftBarrier-rf/gaudp"]


@pytest.mark.slow
def test_killed_runner_resumes_without_redoing_finished_cells(tmp_path):
    plan_path = _write_plan(tmp_path)
    workdir, results = tmp_path / "w", tmp_path / "results"
    argv = [
        sys.executable,
        "-m",
        "workbench.cli",
        "reproduce",
        str(plan_path),
        "--workdir",
        str(workdir),
        "--results",
        str(results),
        "--jobs",
        "1",
        "--no-live",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    first_eval = marker_path(workdir, "eval/LiftBarrier-rf/dp")
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 900
    while not first_eval.exists():  # the first cell (collect, train, eval of DP) finishes, then we kill
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert time.time() < deadline, "the first cell did not finish in 15 min"
        time.sleep(0.5)
    time.sleep(1.0)  # let the next job (GauDP's training) start
    children = _children_of(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(1.0)
    for c in children:  # no orphan keeps writing behind the rerun
        assert not Path(f"/proc/{c}").exists() or "zombie" in Path(f"/proc/{c}/status").read_text().lower()
    before = _markers(workdir)
    cell = results / "tiny-two-cells" / "LiftBarrier-rf" / "dp"
    cell_bytes = {p.name: p.read_bytes() for p in cell.iterdir()}
    assert "eval__LiftBarrier-rf__gaudp.json" not in before

    rerun = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    after = _markers(workdir)
    assert {k: after[k] for k in before} == before  # finished jobs untouched
    assert {p.name: p.read_bytes() for p in cell.iterdir()} == cell_bytes
    runner = Runner(load_plan(plan_path), workdir, results)
    assert all(s.status == "done" for s in runner.states.values())
    for method in ("dp", "gaudp"):
        r = json.loads((results / "tiny-two-cells" / "LiftBarrier-rf" / method / "results.json").read_text())
        assert r["episodes"] == 2 and r["task"] == "LiftBarrier-rf"
        assert {"collect", "train", "eval"} <= set(r["compute"])
        # the recipe the policy was trained with, as the tiny preset has it, rides with the result
        assert r["train_recipe"]["batch_size"] == 4 and r["train_recipe"]["warmup_steps"] == 2
    ledger = [json.loads(x) for x in (results / "tiny-two-cells" / "ledger.jsonl").read_text().splitlines()]
    ids = [x["id"] for x in ledger]
    assert len(ids) == len(set(ids)) == len(runner.states)  # every job ran to completion exactly once
    # a third run has nothing left to do
    again = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "0 job(s) finished" in again.stdout
    # a cell lost from results/ (a failed commit, a reset checkout) is published again from its eval, not rerun
    episodes = (cell / "episodes.jsonl").read_bytes()
    shutil.rmtree(cell)
    again = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "0 job(s) finished" in again.stdout
    assert (cell / "episodes.jsonl").read_bytes() == episodes
    assert json.loads((cell / "results.json").read_text())["episodes"] == 2
    # markers record their protocol: with more episodes asked, the evals run again here, the trainings stand
    (tmp_path / "more").mkdir()
    more = load_plan(_write_plan(tmp_path / "more", TINY_PLAN.replace("episodes = 2", "episodes = 3")))
    here = Runner(more, workdir, tmp_path / "other-results")
    assert {jid for jid, s in here.states.items() if s.status != "done"} == {
        "eval/LiftBarrier-rf/dp",
        "eval/LiftBarrier-rf/gaudp",
    }
    # a fresh machine (no work directory) finds the committed cells done and rebuilds nothing for them
    fresh = Runner(load_plan(plan_path), tmp_path / "fresh", results)
    assert sorted(fresh.states) == ["eval/LiftBarrier-rf/dp", "eval/LiftBarrier-rf/gaudp"]
    assert all(s.status == "done" and s.published for s in fresh.states.values())
    # a changed protocol is not the committed one: its evals run again, with the jobs they need
    changed = Runner(
        load_plan(_write_plan(tmp_path, TINY_PLAN.replace("episodes = 2", "episodes = 3"))),
        tmp_path / "fresh",
        results,
    )
    assert {jid for jid, s in changed.states.items() if s.status == "queued"} == {
        "collect/LiftBarrier-rf",
        "train/LiftBarrier-rf/dp",
        "train/LiftBarrier-rf/gaudp",
        "eval/LiftBarrier-rf/dp",
        "eval/LiftBarrier-rf/gaudp",
    }


@pytest.mark.slow
def test_submitit_engine_runs_a_job_through_its_local_mode(tmp_path):
    plan = load_plan(_write_plan(tmp_path))
    runner = Runner(
        plan,
        tmp_path / "w",
        tmp_path / "results",
        jobs=1,
        engine="submitit-local",
        only=lambda j: j.id == "collect/LiftBarrier-rf",
    )
    assert list(runner.states) == ["collect/LiftBarrier-rf"]
    report = runner.run(poll_s=0.5)
    assert report.done == ["collect/LiftBarrier-rf"] and not report.failed
    rec = json.loads(marker_path(tmp_path / "w", "collect/LiftBarrier-rf").read_text())
    assert rec["engine"] == "submitit" and rec["wall_s"] > 0
    assert (tmp_path / "w" / "data" / "LiftBarrier-rf" / "store.json").exists()  # the real store was written
    # the same markers, whichever engine wrote them: the local engine now has nothing to do
    assert (
        Runner(plan, tmp_path / "w", tmp_path / "results", only=lambda j: j.stage == "collect").run().done
        == []
    )


def test_a_cell_that_cannot_be_published_fails_alone_and_leaves_no_trace(tmp_path, capsys):
    """An evaluation whose files cannot be published (here its episodes.jsonl is gone) fails that job, with
    the reason on stderr, instead of stopping the runner and its other jobs; it leaves no ledger line, no
    marker and no half-published cell, so the rerun publishes it whole."""
    plan = load_plan(_write_plan(tmp_path))
    runner = Runner(plan, tmp_path / "w", tmp_path / "results")
    st = runner.states["eval/LiftBarrier-rf/dp"]
    out = Path(st.job.out)
    out.mkdir(parents=True)
    (out / "results.json").write_text(json.dumps({"task": "LiftBarrier-rf", "successes": 1, "episodes": 2}))
    cell, ledger = tmp_path / "results" / plan.name / "LiftBarrier-rf" / "dp", runner.results / "ledger.jsonl"
    assert runner._finished(st) is False
    assert "eval/LiftBarrier-rf/dp: its results were not published" in capsys.readouterr().err
    assert not marker_path(tmp_path / "w", st.job.id).exists() and not ledger.exists()
    assert not (cell / "results.json").exists()
    episode = {"seed": 1000, "success": True, "wall_s": 1.5, "steps": 9}
    (out / "episodes.jsonl").write_text(json.dumps(episode) + "\n")
    assert runner._finished(st) is True
    assert marker_path(tmp_path / "w", st.job.id).exists() and len(ledger.read_text().splitlines()) == 1
    assert json.loads((cell / "results.json").read_text())["successes"] == 1
    assert (cell / "episodes.jsonl").read_text() == (out / "episodes.jsonl").read_text()
    assert not list(cell.glob(".*.tmp"))  # the atomic copies left no temp files


def _in_thread(runner: Runner, seen: list[str]):
    """Run `runner` in a thread, noting every status its collect job passes through."""
    import threading

    def note(r):
        seen.append(r.states["collect/LiftBarrier-rf"].status)

    out: dict = {}
    t = threading.Thread(target=lambda: out.setdefault("report", runner.run(on_change=note, poll_s=0.1)))
    t.start()
    return t, out


@pytest.mark.slow
def test_two_runners_on_one_work_directory_run_a_job_once(tmp_path):
    """A job's lock keeps a second runner (another --only selection on the same work directory) from
    running it beside the first: it waits, then takes the first's marker; a lock whose holder is gone
    frees the job."""
    from gaudp.experiments.markers import lock_path, try_lock

    plan = load_plan(_write_plan(tmp_path))
    workdir = tmp_path / "w"

    def runner():
        return Runner(plan, workdir, tmp_path / "results", jobs=1, only=lambda j: j.stage == "collect")

    # another holder (here: this test) has the job: the runner waits and starts nothing
    held = try_lock(lock_path(workdir, "collect/LiftBarrier-rf"))
    assert held is not None and try_lock(lock_path(workdir, "collect/LiftBarrier-rf")) is None
    first, seen_first = runner(), []
    t1, out1 = _in_thread(first, seen_first)
    time.sleep(2.0)
    assert seen_first and set(seen_first) == {"elsewhere"} and t1.is_alive()
    log = workdir / "logs" / "collect__LiftBarrier-rf.log"
    assert not log.exists()
    # a second runner comes along while the first will run the job once its holder lets go
    os.close(held)  # the holder stops without finishing: the first runner takes the job
    deadline = time.time() + 60
    while first.states["collect/LiftBarrier-rf"].status != "running":
        assert time.time() < deadline, seen_first
        time.sleep(0.1)
    second, seen_second = runner(), []
    t2, out2 = _in_thread(second, seen_second)
    t1.join(600)
    t2.join(600)
    assert not t1.is_alive() and not t2.is_alive()
    assert out1["report"].done == ["collect/LiftBarrier-rf"] and not out1["report"].failed
    assert out2["report"].done == [] and out2["report"].skipped == ["collect/LiftBarrier-rf"]
    assert "elsewhere" in seen_second and seen_second[-1] == "done"
    assert log.read_text().count("$ gaudp-workbench collect") == 1  # the job ran once
    assert (workdir / "data" / "LiftBarrier-rf" / "store.json").exists()


def test_eta_estimates_come_from_the_committed_ledgers(tmp_path):
    """Before this run has measured a job, a job's estimate is the median of the committed ledgers' most alike
    jobs (same stage, task and method; then the task for an evaluation, the method for the rest; then the
    stage), each at its work over every attempt."""
    plan = load_plan(_write_plan(tmp_path))
    ledger = tmp_path / "results" / plan.name / "ledger.jsonl"
    ledger.parent.mkdir(parents=True)

    def line(jid: str, wall_s: float, cpu_s: float, work_s: float | None = None) -> dict:
        stage, task, *method = jid.split("/")
        out = {"id": jid, "stage": stage, "task": task, "method": "/".join(method) or None}
        return out | {"wall_s": wall_s, "cpu_s": cpu_s} | ({"work_s": work_s} if work_s else {})

    lines = [
        line("train/LiftBarrier-rf/dp", 900.0, 800.0, 3000.0),
        line("train/LiftBarrier-rf/gaudp", 11.0, 8.0),  # resumed at its last step: no cost to learn from
        line("train/PlaceFood-rf/gaudp", 500.0, 400.0, 7000.0),
        line("train/TakePhoto-rf/gaudp", 5000.0, 5000.0),
        line("collect/PlaceFood-rf", 700.0, 410.0),
        line("eval/LiftBarrier-rf/gaudp", 2100.0, 900.0, 2000.0),
        line("eval/PlaceFood-rf/dp", 600.0, 300.0, 600.0),
    ]
    for x in lines[-2:]:
        x["episodes"] = 4  # the tiny plan's evals run 2: half of it
    ledger.write_text("".join(json.dumps(line) + "\n" for line in lines))
    runner = Runner(plan, tmp_path / "w", tmp_path / "results")
    est = {jid: runner.estimates.fresh_s(s.job) for jid, s in runner.states.items()}
    assert est["train/LiftBarrier-rf/dp"] == 3000.0  # its own cell, at its work over every attempt
    assert est["train/LiftBarrier-rf/gaudp"] == 7000.0  # the method's median elsewhere (5000 and 7000)
    assert est["collect/LiftBarrier-rf"] == 410.0  # the stage elsewhere, at the larger of work and CPU
    assert (
        est["eval/LiftBarrier-rf/dp"] == 1000.0
    )  # an evaluation: its task's (not its method's), per episode
    # on two cores (two eval workers, two training threads), half the time
    two = Runner(plan, tmp_path / "w", tmp_path / "results", cores_per_job=2)
    assert two.estimates.fresh_s(two.states["eval/LiftBarrier-rf/dp"].job) == 500.0
    assert two.estimates.fresh_s(two.states["train/LiftBarrier-rf/dp"].job) == 1500.0
    assert (
        two.estimates.fresh_s(two.states["collect/LiftBarrier-rf"].job) == 410.0
    )  # a collection keeps its workers
    # a training given --steps: the alike lines' cost per logged step, times its steps
    lines[1] = line("train/LiftBarrier-rf/gaudp", 900.0, 800.0, 2000.0) | {"steps": 500}
    ledger.write_text("".join(json.dumps(line) + "\n" for line in lines))
    short = load_plan(_write_plan(tmp_path, TINY_PLAN.replace("steps = 0", "steps = 0\n[train]\nsteps = 50")))
    runner = Runner(short, tmp_path / "w", tmp_path / "results")
    assert (
        runner.estimates.fresh_s(runner.states["train/LiftBarrier-rf/gaudp"].job) == 200.0
    )  # 2000 s / 500 x 50
    # a line that counted its steps' CPU seconds outranks wall-time lines as alike (theirs count the wait for a
    # busy core): the method's lines elsewhere are 7000 s and 5000 s of wall time, 1200 CPU seconds
    lines[1] = line("train/TwoRobotsStackCube-rf/gaudp", 900.0, 1250.0, 4000.0) | {
        "core_s": 1200.0,
        "core_measure": "cpu",
    }
    ledger.write_text("".join(json.dumps(line) + "\n" for line in lines))
    runner = Runner(plan, tmp_path / "w", tmp_path / "results")
    assert (
        runner.estimates.fresh_s(runner.states["train/LiftBarrier-rf/gaudp"].job) == 1250.0
    )  # its process's CPU


def test_a_queued_jobs_estimate_leaves_out_what_an_earlier_attempt_kept(tmp_path):
    """A training killed after a checkpoint resumes there and an evaluation keeps its finished seeds, so the
    dry run and the ETA count only the rest: a real tiny training whose latest checkpoint is moved back to
    step 4 of 8, and an evaluation holding one of its two episodes."""
    from gaudp.experiments.progress import kept_fraction
    from gaudp.training.checkpoints import write_marker
    from tests.helpers.policy import tiny_dp
    from tests.helpers.store import synthetic_store

    runner = Runner(load_plan(_write_plan(tmp_path)), tmp_path / "w", tmp_path / "results")
    train, ev = runner.states["train/LiftBarrier-rf/dp"], runner.states["eval/LiftBarrier-rf/dp"]
    fresh = {s.job.id: runner.estimates.fresh_s(s.job) for s in (train, ev)}
    assert (
        runner.estimates.todo_s(train.job) == fresh[train.job.id] and kept_fraction(train.job) == 0.0
    )  # nothing yet
    tiny_dp(synthetic_store(tmp_path / "store", T=12, episodes=2).path, train.job.out, steps=8)
    assert kept_fraction(train.job) == 1.0
    write_marker(Path(train.job.out) / "checkpoints" / "latest.json", "step_00000004", 4)
    assert kept_fraction(train.job) == 0.5
    assert runner.estimates.todo_s(train.job) == pytest.approx(fresh[train.job.id] / 2)
    cell = ROOT / "results" / "cpu-main" / "LiftBarrier-rf" / "dp" / "episodes.jsonl"
    Path(ev.job.out).mkdir(parents=True)
    (Path(ev.job.out) / "episodes.jsonl").write_text(cell.read_text().splitlines()[0] + "\n")
    assert kept_fraction(ev.job) == 0.5 and runner.estimates.todo_s(ev.job) == pytest.approx(
        fresh[ev.job.id] / 2
    )
    (Path(ev.job.out) / "episodes.jsonl").write_text("not json\n")  # unreadable rows keep nothing
    assert kept_fraction(ev.job) == 0.0


def test_cores_per_job_give_trainings_threads_and_evaluations_workers(tmp_path):
    """--cores-per-job 2: trainings and reconstructor finetunes run two torch threads, evaluations two worker
    processes, collections keep the plan's workers (they decide the store's demos), and the runner runs half
    as many jobs at once."""
    plan = load_plan(ROOT / "plans" / "cpu-main.toml")
    one = Runner(plan, tmp_path / "w", tmp_path / "results").all_jobs
    two_runner = Runner(plan, tmp_path / "w", tmp_path / "results", cores_per_job=2)
    two = two_runner.all_jobs
    assert two_runner.slots == max(1, len(os.sched_getaffinity(0)) // 2)
    train, recon = two["train/PlaceFood-rf/dp3/xyzrgb"], two["recon/PlaceFood-rf"]
    assert (train.threads, one["train/PlaceFood-rf/dp3/xyzrgb"].threads) == (2, 1)
    assert train.argv == one["train/PlaceFood-rf/dp3/xyzrgb"].argv
    assert recon.threads == 2 and recon.argv[recon.argv.index("--threads") + 1] == "2"
    ev = two["eval/PlaceFood-rf/dp"].argv
    assert ev[ev.index("--workers") + 1] == "2"
    assert two["collect/PlaceFood-rf"].argv == one["collect/PlaceFood-rf"].argv
    assert two["eval/PlaceFood-rf/dp"].protocol == one["eval/PlaceFood-rf/dp"].protocol
    with pytest.raises(BadInputError, match="cores-per-job"):
        Runner(plan, tmp_path / "w", tmp_path / "results", cores_per_job=0)


class _StartRecorder:
    """An engine that records what it was asked to start and reports each job failed at the next poll: the
    runner's scheduling without running anything."""

    name = "record"

    def __init__(self):
        self.started: list = []

    def start(self, job, log):
        self.started.append(job)
        return job

    def poll(self, handle):
        return 1, 0.0

    def stop(self, handles):
        pass


@pytest.mark.parametrize("slots,workers", [(2, [1, 1, 1, 1, 2]), (1, [1, 1, 1, 1, 1]), (3, [1, 1, 1, 1, 2])])
def test_the_last_evaluation_to_start_takes_the_idle_slots_as_workers(tmp_path, slots, workers):
    """cpu-lb-frames' five evaluations on a fresh results folder: each starts with the plan's one worker while
    others wait; the last, with nothing left to start, takes every slot that would stay idle. On three slots
    the fourth and fifth start together (the first three end at one poll), so the fifth takes the one slot
    the fourth leaves."""
    runner = Runner(
        load_plan(ROOT / "plans" / "cpu-lb-frames.toml"), tmp_path / "w", tmp_path / "r", jobs=slots
    )
    runner.engine = _StartRecorder()
    runner.run(poll_s=0.0)
    assert [j.workers for j in runner.engine.started] == workers
    assert len({j.id for j in runner.engine.started}) == 5
    # more workers change how soon the episodes are there, not which: the protocol is the plan's
    assert all(j.protocol == runner.all_jobs[j.id].protocol for j in runner.engine.started)


def test_a_running_trainings_eta_is_its_own_remaining_steps(tmp_path):
    """The live view and the ETA read a training's progress from its own files: a real tiny run, then the same
    run as a killed one leaves it (its metrics cut after step 2 of 6)."""
    from gaudp.experiments.progress import train_progress
    from tests.helpers.policy import tiny_dp
    from tests.helpers.store import synthetic_store

    out = tmp_path / "run"
    assert train_progress(out) is None  # nothing logged yet
    tiny_dp(synthetic_store(tmp_path / "store", T=12, episodes=2).path, out, steps=6)
    done = train_progress(out)
    assert (done.done, done.total, done.left_s) == (6, 6, 0.0)
    metrics = out / "metrics.jsonl"
    lines = metrics.read_text().splitlines()
    assert [json.loads(x)["step"] for x in lines][-1] == 6
    kept = [json.loads(x) for x in lines if json.loads(x)["step"] <= 2]
    for row, seconds in zip(kept, (1.0, 3.0), strict=True):  # step times chosen, so the estimate is known
        row["step_time_s"] = seconds
    torn = '{"step": 3, "lo'  # a torn last line, as a kill leaves it
    metrics.write_text("".join(json.dumps(r) + "\n" for r in kept) + torn)
    mid = train_progress(out)
    assert (mid.done, mid.total) == (2, 6) and mid.left_s == pytest.approx(12.0)  # 4 steps at the median 3 s
    # a job started after these metrics were written (a restart from step 0) has logged nothing of its own yet
    written = metrics.stat().st_mtime
    assert train_progress(out, since=written + 1.0) is None
    assert train_progress(out, since=written - 1.0).done == 2


def test_queued_estimates_run_at_the_pace_of_this_machines_running_trainings(tmp_path):
    """The committed ledgers come from other machines: a running training whose steps take twice what its
    alike ledger line took doubles the queued jobs' share of the ETA."""
    plan = load_plan(_write_plan(tmp_path))
    ledger = tmp_path / "results" / plan.name / "ledger.jsonl"
    ledger.parent.mkdir(parents=True)
    measured = {"stage": "train", "task": "LiftBarrier-rf", "steps": 8, "core_measure": "cpu", "cpu_s": 0.0}
    lines = [
        measured | {"id": f"train/LiftBarrier-rf/{m}", "method": m, "core_s": c}
        for m, c in (("dp", 80.0), ("gaudp", 160.0))
    ]
    ledger.write_text("".join(json.dumps(x) + "\n" for x in lines))
    runner = Runner(plan, tmp_path / "w", tmp_path / "results")
    assert runner.pace() == 1.0  # nothing running: the ledgers' pace
    st = runner.states["train/LiftBarrier-rf/dp"]
    st.status, st.started = "running", time.time() - 5.0
    out = Path(st.job.out)
    out.mkdir(parents=True)
    (out / "config.json").write_text(json.dumps({"train": {"steps": 8}}))
    (out / "metrics.jsonl").write_text(
        "".join(json.dumps({"step": i, "step_time_s": 20.0}) + "\n" for i in (1, 2))
    )
    assert runner.pace() == pytest.approx(2.0)  # 8 steps at 20 s, against the 80 s its ledger line took
    queued = [s.job for s in runner.states.values() if s.status == "queued"]
    assert any(j.id == "train/LiftBarrier-rf/gaudp" for j in queued)
    expected = 2.0 * sum(runner.estimates.todo_s(j) for j in queued) + 6 * 20.0  # and its own 6 steps left
    assert runner.eta_s() == pytest.approx(expected / runner.slots)


def test_a_running_evaluations_eta_is_its_episodes_left_over_its_workers(tmp_path):
    """An evaluation's progress is read from its episodes.jsonl: the committed TwoRobotsStackCube-rf DP cell
    (15 of 100), whole and as a run cut after 40 episodes with a torn line, its workers sharing the rest."""
    from gaudp.experiments.jobs import Job
    from gaudp.experiments.progress import job_progress

    cell = ROOT / "results" / "cpu-main" / "TwoRobotsStackCube-rf" / "dp" / "episodes.jsonl"
    out = tmp_path / "eval"
    out.mkdir()
    job = Job(
        "eval/T/dp",
        "eval",
        "TwoRobotsStackCube-rf",
        "dp",
        ["eval", "--workers", "2"],
        out=str(out),
        protocol={"episodes": 100, "seed_start": 1000},
    )
    assert job_progress(job) is None
    (out / "episodes.jsonl").write_text(cell.read_text())
    whole = job_progress(job)
    assert (whole.done, whole.total, whole.successes, whole.left_s) == (100, 100, 15, 0.0)
    first = [json.loads(x) for x in cell.read_text().splitlines()[:40]]
    for i, row in enumerate(first):  # episode times chosen: 20 of 10 s and 20 of 30 s
        row["wall_s"] = 10.0 if i % 2 else 30.0
    (out / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in first) + '{"seed": 10')
    cut = job_progress(job)
    # 60 episodes left at the median 30 s (the higher middle of an even count), shared by two workers
    assert (cut.done, cut.total) == (40, 100) and cut.left_s == pytest.approx(900.0)
    assert cut.note("episode").startswith("episode 40/100, ")


def test_a_runner_with_nothing_changing_still_reports_on_its_heartbeat(tmp_path):
    """--no-live logs a line per change and one every heartbeat without: here the one ready job waits on a lock
    this test holds (another runner's, as far as the runner can tell), so only the heartbeat calls back."""
    from gaudp.experiments.markers import lock_path, try_lock

    runner = Runner(load_plan(_write_plan(tmp_path)), tmp_path / "w", tmp_path / "results")
    waiting = [s.job.id for s in runner.ready()]
    assert waiting == ["collect/LiftBarrier-rf"]  # the others wait for it
    held = [try_lock(lock_path(tmp_path / "w", jid)) for jid in waiting]
    calls: list[float] = []

    class Enough(Exception):
        pass

    def on_change(r):
        calls.append(time.time())
        if len(calls) >= len(waiting) + 3:
            raise Enough

    try:
        with pytest.raises(Enough):
            runner.run(on_change=on_change, poll_s=0.02, heartbeat_s=0.2)
    finally:
        for fd in held:
            os.close(fd)
    assert all(runner.states[jid].status == "elsewhere" for jid in waiting)
    beats = calls[len(waiting) :]  # after one change per job going elsewhere, the heartbeats
    assert all(b - a >= 0.19 for a, b in itertools.pairwise(beats))


def test_a_probe_plan_gives_every_training_its_config_overrides(tmp_path):
    """[train] set reaches each training as --set KEY=VALUE (a nested TOML table as dotted keys), its cells
    count the parameters of the overridden architecture, and an override the policy refuses names the plan."""
    probe = load_plan(ROOT / "plans" / "probe-image-dropout.toml")
    jobs = build_jobs(probe, "/w")
    argv = jobs["train/LiftBarrier-rf/gaudp"].argv
    assert argv[argv.index("--set") + 1] == "image_dropout=0.3" and "reliance/LiftBarrier-rf/gaudp" in jobs
    wide = TINY_PLAN.replace(
        "steps = 0",
        'steps = 0\n[train]\nset = { fusion_hidden = 12, unet.kernel_size = 3, "train.lr" = 5e-4 }',
    )
    jobs = build_jobs(load_plan(_write_plan(tmp_path, wide)), "/w")
    argv = jobs["train/LiftBarrier-rf/gaudp"].argv
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert sets == ["fusion_hidden=12", "unet.kernel_size=3", "train.lr=0.0005"]
    # the prefuse conv at hidden 12 instead of tiny's 8: (3 + 14) x 3 x 3 x 4 + 4 + 3 x 4 = 628 more
    hidden = TINY_PLAN.replace("steps = 0", "steps = 0\n[train]\nset = { fusion_hidden = 12 }")
    plain, wider = (build_jobs(load_plan(_write_plan(tmp_path, t)), "/w") for t in (TINY_PLAN, hidden))
    counts = [j["eval/LiftBarrier-rf/gaudp"].protocol["parameters"] for j in (plain, wider)]
    assert counts[1] - counts[0] == 628
    bad = TINY_PLAN.replace(
        "steps = 0", "steps = 0\n[train]\nset = { image_dropout = 0.3 }"
    )  # DP has no grids
    with pytest.raises(BadInputError, match=r"plan.toml \[train\] set, for dp: .*image_dropout"):
        build_jobs(load_plan(_write_plan(tmp_path, bad)), "/w")


def test_a_cell_published_by_a_stopped_runner_is_recorded_and_committed_at_the_next_start(
    tmp_path, monkeypatch
):
    """A runner stopped between publishing a cell and writing its ledger line, marker and commit: the next one
    writes the line and the marker from the cell's own episodes and commits what was left uncommitted."""
    for who in ("AUTHOR", "COMMITTER"):  # the runner commits as whoever runs it; here, a test identity
        monkeypatch.setenv(f"GIT_{who}_NAME", "t")
        monkeypatch.setenv(f"GIT_{who}_EMAIL", "t@t")
    repo = tmp_path / "repo"
    repo.mkdir()
    git = ["git", "-C", str(repo)]
    subprocess.run([*git, "init", "-q"], check=True)
    (repo / "README").write_text("x\n")
    subprocess.run([*git, "add", "README"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "init"], check=True)
    plan, workdir = load_plan(_write_plan(tmp_path)), tmp_path / "w"
    pick = lambda j: j.id == "eval/LiftBarrier-rf/dp"  # noqa: E731
    job = Runner(plan, workdir, repo / "results", only=pick).all_jobs["eval/LiftBarrier-rf/dp"]
    episodes = "".join(
        json.dumps({"seed": s, "success": s == 1000, "steps": 9, "wall_s": 2.0}) + "\n" for s in (1000, 1001)
    )
    result = {**job.protocol, "task": "LiftBarrier-rf", "successes": 1, "episodes": 2, "success_rate": 0.5}
    for folder in (Path(job.out), repo / "results" / plan.name / "LiftBarrier-rf" / "dp"):
        folder.mkdir(parents=True)
        (folder / "episodes.jsonl").write_text(episodes)
        (folder / "results.json").write_text(json.dumps(result))
    runner = Runner(plan, workdir, repo / "results", only=pick, commit=True)
    assert runner.states[job.id].published and runner.run().done == []
    ledger = repo / "results" / plan.name / "ledger.jsonl"
    (line,) = [json.loads(x) for x in ledger.read_text().splitlines()]
    assert line["id"] == job.id and line["episodes"] == 2 and line["work_s"] == 4.0
    assert marker_path(workdir, job.id).exists()
    status = subprocess.run([*git, "status", "--porcelain"], capture_output=True, text=True, check=True)
    assert status.stdout == ""  # the cell and its ledger line are committed
    log = subprocess.run([*git, "log", "--name-only", "-1"], capture_output=True, text=True, check=True)
    assert "results/tiny-two-cells/LiftBarrier-rf/dp/results.json" in log.stdout


def test_a_ledger_line_after_a_torn_one_starts_on_its_own_line(tmp_path):
    """A kill mid-write leaves a last line without its newline; the next finished job's line must not be glued
    onto it (that would lose both to the reader, which skips what does not parse)."""
    from gaudp.experiments.ledger import read_ledger_lines

    runner = Runner(load_plan(_write_plan(tmp_path)), tmp_path / "w", tmp_path / "results")
    ledger = runner._append_ledger({"id": "a", "stage": "train"})
    with open(ledger, "a") as fh:
        fh.write('{"id": "torn", "sta')
    runner._append_ledger({"id": "b", "stage": "eval"})
    assert [r["id"] for r in read_ledger_lines(ledger)] == ["a", "b"]


def test_uncommitted_result_files_are_found_whatever_their_names(tmp_path, monkeypatch):
    """git quotes a path with a space or a non-ASCII letter in its plain status; a result file so named must
    still be committed, as must a renamed one (listed under its new name)."""
    from gaudp.experiments.publish import uncommitted_files

    for who in ("AUTHOR", "COMMITTER"):
        monkeypatch.setenv(f"GIT_{who}_NAME", "t")
        monkeypatch.setenv(f"GIT_{who}_EMAIL", "t@t")
    git = ["git", "-C", str(tmp_path)]
    subprocess.run([*git, "init", "-q"], check=True)
    results = tmp_path / "results"
    results.mkdir()
    (results / "old.json").write_text("{}")
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "init"], check=True)
    subprocess.run([*git, "mv", "results/old.json", "results/new.json"], check=True)
    for name in ("a cell.json", "café.json"):
        (results / name).write_text("{}")
    found = sorted(p.name for p in uncommitted_files(results))
    assert found == ["a cell.json", "café.json", "new.json"]


def test_a_job_with_a_stale_marker_is_taken_as_done_once_another_runner_finishes_it(tmp_path):
    """Two runners on one work directory: a marker of another protocol makes the job run again; while this
    runner waits for the other to run it, the other's fresh marker (the plan's protocol) makes it done here,
    so it does not run twice. The stale marker alone, or a fresh one of yet another protocol, does not."""
    plan, workdir = load_plan(_write_plan(tmp_path)), tmp_path / "w"
    jid = "eval/LiftBarrier-rf/dp"
    job = Runner(plan, workdir, tmp_path / "results").all_jobs[jid]
    marker = marker_path(workdir, jid)
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps({"id": jid, "protocol": {"episodes": 1}}))
    runner = Runner(plan, workdir, tmp_path / "results", only=lambda j: j.id == jid)
    st = runner.states[jid]
    assert st.status != "done" and st.stale_marker is not None
    assert not runner._done_elsewhere(st)
    t = marker.stat().st_mtime_ns
    marker.write_text(json.dumps({"id": jid, "protocol": {"episodes": 3}}))
    os.utime(marker, ns=(t + 10**6, t + 10**6))
    assert not runner._done_elsewhere(st)
    marker.write_text(json.dumps({"id": jid, "protocol": job.protocol, "wall_s": 5.0}))
    os.utime(marker, ns=(t + 2 * 10**6, t + 2 * 10**6))
    assert runner._done_elsewhere(st) and st.status == "done" and st.wall_s == 5.0


def test_a_committed_cell_of_the_plans_protocol_stands_beside_an_outdated_marker(tmp_path, capsys):
    """A marker here from an older protocol, and the cell committed under the current one (by another machine):
    the cell is done, not evaluated again over its committed files; without the committed cell it runs again
    and the warning says why."""
    plan, workdir = load_plan(_write_plan(tmp_path)), tmp_path / "w"
    jid = "eval/LiftBarrier-rf/dp"
    job = Runner(plan, workdir, tmp_path / "results").all_jobs[jid]
    marker = marker_path(workdir, jid)
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps({"id": jid, "protocol": {**job.protocol, "episodes": 1}}))
    pick = lambda j: j.id == jid  # noqa: E731
    st = Runner(plan, workdir, tmp_path / "results", only=pick).states[jid]
    assert st.status == "queued" and "it runs again" in capsys.readouterr().err
    cell = tmp_path / "results" / plan.name / "LiftBarrier-rf" / "dp"
    cell.mkdir(parents=True)
    (cell / "episodes.jsonl").write_text(
        "".join(json.dumps({"seed": s, "success": True}) + "\n" for s in (1000, 1001))
    )
    (cell / "results.json").write_text(
        json.dumps({**job.protocol, "task": "LiftBarrier-rf", "success_rate": 1.0})
    )
    st = Runner(plan, workdir, tmp_path / "results", only=pick).states[jid]
    assert (st.status, st.published) == ("done", True) and "it runs again" not in capsys.readouterr().err
