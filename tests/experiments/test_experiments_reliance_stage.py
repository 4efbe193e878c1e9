"""The runner's reliance stage: each listed cell's input reliance is measured on a held-out store, published
beside its result and rendered by `results`, and it never makes the runner train a committed cell again."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from gaudp.errors import BadInputError
from gaudp.experiments.jobs import build_jobs
from gaudp.experiments.markers import marker_path
from gaudp.experiments.plan import load_plan
from gaudp.experiments.runner import Runner
from tests.helpers.paths import ROOT

PLAN = """
name = "tiny-reliance"
preset = "tiny"
tasks = ["LiftBarrier-rf"]
methods = ["dp"]
[collect]
episodes = 1
[recon]
heldout_episodes = 1
[eval]
episodes = 1
seed_start = 1000
max_steps = 12
inference_steps = { dp = 2 }
[reliance]
methods = ["dp"]
windows = 4
"""


def _plan(tmp_path, text=PLAN):
    p = tmp_path / "plan.toml"
    p.write_text(text)
    return p


def test_reliance_jobs_measure_the_trained_policy_on_the_heldout_store(tmp_path):
    jobs = build_jobs(load_plan(_plan(tmp_path)), "/w")
    rel = jobs["reliance/LiftBarrier-rf/dp"]
    assert rel.deps == ["train/LiftBarrier-rf/dp", "collect-heldout/LiftBarrier-rf"]
    argv = rel.argv
    assert argv[argv.index("--ckpt") + 1] == "/w/train/LiftBarrier-rf/dp"
    assert argv[argv.index("--data") + 1] == "/w/heldout/LiftBarrier-rf"
    assert argv[argv.index("--inference-steps") + 1] == "2"  # the main protocol's denoising steps
    assert rel.protocol["windows"] == 4 and rel.protocol["inference_steps"] == 2
    # the trained cell's recipe is part of it, as for its eval: a retrained cell is measured again
    assert rel.protocol["parameters"] == jobs["eval/LiftBarrier-rf/dp"].protocol["parameters"] > 0
    # a plan without a reliance section (and no reconstructor to compare) collects no held-out store
    bare = build_jobs(load_plan(_plan(tmp_path, PLAN.split("[reliance]")[0])), "/w")
    assert not any(j.startswith(("reliance/", "collect-heldout/")) for j in bare)


def test_reliance_of_a_fixed_checkpoint_and_under_named_protocols_only(tmp_path):
    """A shipped checkpoint's reliance waits for the held-out store alone; with only named protocols the
    denoising steps come from the first protocol that evaluates the method."""
    text = PLAN.replace(
        "[reliance]", '[checkpoints]\n"LiftBarrier-rf/dp" = "checkpoints/dp_LiftBarrier-rf_cpu"\n[reliance]'
    )
    rel = build_jobs(load_plan(_plan(tmp_path, text)), "/w")["reliance/LiftBarrier-rf/dp"]
    assert rel.deps == ["collect-heldout/LiftBarrier-rf"] and "parameters" not in rel.protocol
    assert rel.argv[rel.argv.index("--ckpt") + 1] == "checkpoints/dp_LiftBarrier-rf_cpu"
    named = """
name = "tiny-named"
preset = "tiny"
tasks = ["LiftBarrier-rf"]
methods = ["dp", "dp3"]
[collect]
episodes = 1
[recon]
heldout_episodes = 1
[reliance]
methods = ["dp"]
[[eval]]
name = "other"
methods = ["dp3"]
inference_steps = { dp = 7 }
[[eval]]
name = "mine"
inference_steps = { dp = 3 }
"""
    argv = build_jobs(load_plan(_plan(tmp_path, named)), "/w")["reliance/LiftBarrier-rf/dp"].argv
    assert argv[argv.index("--inference-steps") + 1] == "3"  # "mine" evaluates dp; "other" does not


@pytest.mark.parametrize(
    "old,new,names",
    [
        ('methods = ["dp"]\nwindows', 'methods = ["dp3"]\nwindows', r"\[reliance\]"),
        ("windows = 4", "windows = 1", "windows"),
        ("windows = 4", "windows = 4\nbogus = 1", "bogus"),
        ("heldout_episodes = 1", "heldout_episodes = 1\nheldout_seed_start = 999", "heldout_seed_start"),
    ],
)
def test_bad_reliance_sections_name_the_field(tmp_path, old, new, names):
    with pytest.raises(BadInputError, match=names):
        load_plan(_plan(tmp_path, PLAN.replace(old, new)))


def test_the_runner_measures_publishes_and_renders_reliance_without_retraining(tmp_path):
    plan_path, workdir, results = _plan(tmp_path), tmp_path / "w", tmp_path / "results"
    argv = [sys.executable, "-m", "workbench.cli", "reproduce", str(plan_path), "--workdir", str(workdir)]
    argv += ["--results", str(results), "--jobs", "1", "--no-live"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    published = results / "tiny-reliance" / "LiftBarrier-rf" / "dp" / "reliance.json"
    rel = json.loads(published.read_text())
    # what the command measured under, not what the plan asked: the runner checks them before publishing
    assert rel["method"] == "dp" and rel["windows"] == 4 and rel["inference_steps"] == 2
    assert (
        rel["parameters"]
        == json.loads((results / "tiny-reliance" / "LiftBarrier-rf" / "dp" / "results.json").read_text())[
            "parameters"
        ]
    )
    assert set(rel["inputs_rad"]) == {"images", "state"} and rel["noise_rad"] > 0
    assert rel["store"] == str(workdir / "heldout" / "LiftBarrier-rf")  # outside the checkout: kept whole
    assert rel["plan"]["name"] == "tiny-reliance"
    md = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "results", str(results)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert md.returncode == 0, md.stderr[-2000:]
    row = next(ln for ln in md.stdout.splitlines() if ln.startswith("| LiftBarrier-rf | DP | tiny-reliance"))
    assert f"{rel['inputs_rad']['images']:.4f}" in row

    # a fresh machine: the committed cell and its reliance stand, and nothing is trained for them
    fresh = Runner(load_plan(plan_path), tmp_path / "fresh", results)
    assert all(s.status == "done" for s in fresh.states.values())
    assert "train/LiftBarrier-rf/dp" not in fresh.states
    # reliance lost from results/ with the training gone: the committed eval does not bring a training back
    published.unlink()
    fresh = Runner(load_plan(plan_path), tmp_path / "fresh", results)
    assert "train/LiftBarrier-rf/dp" not in fresh.states
    assert "reliance/LiftBarrier-rf/dp" not in fresh.states
    # ...but where the training is on disk, it rides along
    here = Runner(load_plan(plan_path), workdir, results)
    assert marker_path(workdir, "train/LiftBarrier-rf/dp").exists()
    assert here.states["reliance/LiftBarrier-rf/dp"].status == "done"  # its own marker stands
    marker_path(workdir, "reliance/LiftBarrier-rf/dp").unlink()
    here = Runner(load_plan(plan_path), workdir, results)
    assert here.states["reliance/LiftBarrier-rf/dp"].status == "queued"
    assert here.states["train/LiftBarrier-rf/dp"].status == "done"
    # named by --only on a machine without the training: still never a reason to train
    named = Runner(load_plan(plan_path), tmp_path / "fresh", results, only=lambda j: j.stage == "reliance")
    assert set(named.states) <= {"eval/LiftBarrier-rf/dp"}
