"""Training recipes: "paper" pretrains from RGB alone and finetunes with L_rgb + alpha * L_depth (no pose term);
"supervised" (the shipped models') adds depth and pose targets. Old metas read back as supervised, a run resumes
under its own recipe, and plans pass the recipe to the finetune job."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from gaudp.config import from_dict, preset
from gaudp.errors import BadInputError
from gaudp.recon.checkpoint import read_meta
from gaudp.recon.config import ReconConfig
from gaudp.recon.train import RECIPES, TrainConfig, compute_loss, recipe_overrides, run_recipe, train
from tests.helpers.cli import error_of, invoke
from tests.helpers.paths import ROOT
from tests.helpers.recon import RandomBatches, tiny_model_and_batch


def _cfg(recipe: str, stage: str) -> TrainConfig:
    base = dataclasses.replace(preset(TrainConfig, "cpu"), lpips_weight=0.0)  # alpha 0.5, pose 0.1
    return dataclasses.replace(base, stage=stage, recipe=recipe, **recipe_overrides(recipe, stage))


def _perturbed_targets(batch, depth: bool, pose: bool):
    """The same images and render cameras, other depth and/or context-pose targets."""
    return dataclasses.replace(
        batch,
        render_depth=batch.render_depth * 1.5 + 0.2 if depth else batch.render_depth,
        context_cam0_from_cam=batch.context_cam0_from_cam + 0.3 if pose else batch.context_cam0_from_cam,
    )


def _loss(model, batch, tcfg) -> float:
    with torch.no_grad():
        return compute_loss(model, batch, tcfg)[0].item()


@pytest.fixture(scope="module")
def model_and_batch():
    _, model, batch = tiny_model_and_batch(seed=3, B=2)
    return model, batch


def test_paper_pretraining_sees_neither_depth_nor_pose_targets(model_and_batch):
    model, batch = model_and_batch
    tcfg = _cfg("paper", "pretrain")
    assert (tcfg.alpha_depth, tcfg.pose_weight) == (0.0, 0.0)
    base = _loss(model, batch, tcfg)
    assert _loss(model, _perturbed_targets(batch, depth=True, pose=True), tcfg) == base
    # the supervised recipe does use both
    sup = _cfg("supervised", "pretrain")
    ref = _loss(model, batch, sup)
    assert _loss(model, _perturbed_targets(batch, depth=True, pose=False), sup) != ref
    assert _loss(model, _perturbed_targets(batch, depth=False, pose=True), sup) != ref


def test_paper_finetuning_is_rgb_plus_alpha_depth(model_and_batch):
    model, batch = model_and_batch
    tcfg = _cfg("paper", "finetune")
    assert (tcfg.alpha_depth, tcfg.pose_weight) == (0.5, 0.0)
    base = _loss(model, batch, tcfg)
    assert _loss(model, _perturbed_targets(batch, depth=False, pose=True), tcfg) == base
    assert _loss(model, _perturbed_targets(batch, depth=True, pose=False), tcfg) != base


def test_a_recipe_refuses_weights_it_does_not_have():
    with pytest.raises(BadInputError, match="no depth loss at pretrain") as e:
        TrainConfig(stage="pretrain", recipe="paper", alpha_depth=0.5, pose_weight=0.0)
    assert e.value.field == "alpha_depth"
    with pytest.raises(BadInputError, match="no pose loss at finetune") as e:
        TrainConfig(stage="finetune", recipe="paper", pose_weight=0.1)
    assert e.value.field == "pose_weight"
    with pytest.raises(BadInputError) as e:
        recipe_overrides("nerf", "pretrain")
    assert e.value.field == "recipe"


def test_old_metas_read_as_supervised_and_runs_resume_under_their_own_recipe(tmp_path):
    for name in ("recon_pretrain_cpu", "recon_slim_cpu"):
        old = from_dict(TrainConfig, read_meta(ROOT / "checkpoints" / name)["train"])
        assert old.recipe == "supervised" and old.pose_weight == 0.1
    cfg = preset(ReconConfig, "tiny")
    tcfg = dataclasses.replace(_cfg("paper", "pretrain"), steps=1, ckpt_every=1, batch_size=1, render_views=0)
    train(tmp_path / "run", tcfg, RandomBatches(cfg), model_cfg=cfg, progress=False)
    meta = read_meta(tmp_path / "run" / "final.ckpt")
    assert (
        meta["recipe"] == "paper" and meta["train"]["recipe"] == "paper" and meta["train"]["alpha_depth"] == 0
    )
    assert run_recipe(tmp_path / "run") == "paper"
    assert run_recipe(tmp_path / "none") is None
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "run.json").write_text(
        json.dumps({"train": {"stage": "pretrain", "alpha_depth": 0.5}})
    )
    assert run_recipe(tmp_path / "old") == "supervised"


@pytest.mark.parametrize(
    "extra, error",
    [
        (
            ["--recipe", "paper", "--alpha-depth", "0.5"],
            "error: --alpha-depth: 0.5: the paper recipe has no depth loss at pretrain",
        ),
        (["--recipe", "nerf"], "error: --recipe: expected one of paper, supervised"),
    ],
    ids=["contradiction", "unknown-recipe"],
)
def test_cli_refuses_a_bad_recipe_before_rendering_any_scene(tmp_path, extra, error):
    pretrain = ["train-recon", "pretrain", "--scenes", str(tmp_path / "scenes"), "--preset", "tiny"]
    r = invoke([*pretrain, *extra, "--out", str(tmp_path / "pre")])
    assert error_of(r).startswith(error)
    assert not (tmp_path / "scenes").exists()


def test_plans_pass_the_recipe_to_the_finetune_job(tmp_path):
    from gaudp.experiments.jobs import build_jobs
    from gaudp.experiments.plan import RECON_RECIPES, load_plan

    assert RECON_RECIPES == RECIPES
    text = (
        'name = "p"\npreset = "tiny"\ntasks = ["LiftBarrier-rf"]\nmethods = ["gaudp"]\n'
        '[recon]\ninit = "checkpoints/recon_slim_cpu"\nsteps = 10\n'
    )
    (tmp_path / "default.toml").write_text(text)
    (tmp_path / "paper.toml").write_text(text + 'recipe = "paper"\n')
    (tmp_path / "bad.toml").write_text(text + 'recipe = "nerf"\n')
    for name, want in (("default", "supervised"), ("paper", "paper")):
        argv = build_jobs(load_plan(tmp_path / f"{name}.toml"), tmp_path / "w")["recon/LiftBarrier-rf"].argv
        assert argv[argv.index("--recipe") + 1] == want
    with pytest.raises(BadInputError, match="recipe"):
        load_plan(tmp_path / "bad.toml")
