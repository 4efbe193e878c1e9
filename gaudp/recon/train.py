"""Pretraining and finetuning loops: L = L_rgb + alpha * L_depth (+ pose, + LPIPS when available).

NoPoSplat's recipe: render the predicted Gaussians at the *ground-truth* relative
poses of the context and held-out views, AdamW (0.9, 0.95), wd 0.05, linear warm-up then cosine to
0.1 x lr, grad-norm clip 0.5. GauDP adds alpha * L_depth at finetuning (paper eq. 4; depth in metres,
camera z, L1 where the ground truth is valid and the render is opaque).

Two named recipes (`TrainConfig.recipe`, recorded in every run's meta):
- "paper": as the paper trains. Pretraining is RGB rendering losses only (MSE, + LPIPS when its weights
  are on disk): NoPoSplat's pretrained model never sees depth or a pose target; poses only place the
  render cameras. Finetuning is eq. 4, L_rgb + alpha * L_depth, with no pose term.
- "supervised": what the shipped cpu reconstructors were trained with. Both stages add a pose term on the
  predicted cam0_from_cam of the context views, and pretraining adds alpha * L_depth too: from scratch on a
  CPU, without a MASt3R initialisation, the relative pose is what a pose-free model learns last and least
  stably, and depth supervision gets geometry right in a few thousand steps.

Runs resume exactly: the run directory keeps step checkpoints (weights + optimizer + scheduler +
sampling generator) and metrics.jsonl is cut back to the resumed step (gaudp.training: the schedule,
metrics log, step checkpoints, NaN/Inf stop and devices shared with the policy trainer).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from gaudp.config import from_dict, register_presets, renamed_fields, to_dict
from gaudp.errors import BadInputError, MismatchError
from gaudp.io import atomic_write_json
from gaudp.recon import checkpoint as ckpt
from gaudp.recon.config import ReconConfig
from gaudp.recon.data import ReconBatch
from gaudp.recon.metrics import Lpips, load_lpips, lpips_status, psnr, ssim
from gaudp.recon.model import ReconModel
from gaudp.splat import rasterize
from gaudp.training import (
    RECON_STEPS,
    MetricsLog,
    StepCheckpoints,
    StopBetweenSteps,
    check_finite_loss,
    resolve_device,
    warmup_cosine,
)
from gaudp.types import Camera, Gaussians

STAGES = ("pretrain", "finetune")
RECIPES = ("paper", "supervised")
# loss weights a recipe fixes at zero, by stage; the rest come from the preset (or the user's flags)
_RECIPE_ZEROS = {
    ("paper", "pretrain"): ("alpha_depth", "pose_weight"),
    ("paper", "finetune"): ("pose_weight",),
}
_ZERO_WHY = {"alpha_depth": "no depth loss", "pose_weight": "no pose loss"}


def recipe_overrides(recipe: str, stage: str) -> dict[str, float]:
    """The TrainConfig fields `recipe` sets for `stage` (the paper recipe zeroes the supervised terms)."""
    if recipe not in RECIPES:
        raise BadInputError(f"expected one of {', '.join(RECIPES)}, got {recipe!r}", field="recipe")
    return {name: 0.0 for name in _RECIPE_ZEROS.get((recipe, stage), ())}


@renamed_fields(grad_clip="grad_clip_norm")  # as saved checkpoints' "train" meta spells it
@dataclass
class TrainConfig:
    stage: str = "pretrain"
    steps: int = 20
    batch_size: int = 2
    lr: float = 2e-4
    weight_decay: float = 0.05
    warmup_steps: int = 5
    min_lr_ratio: float = 0.1
    grad_clip_norm: float = 0.5
    alpha_depth: float = 0.1  # GauDP's alpha; metres, L1
    pose_weight: float = 0.1
    lpips_weight: float = 0.05  # NoPoSplat's weight; used only when LPIPS weights are on disk (perceptual.py)
    # weight of a structural term (1 - SSIM) on the rendered views, 3DGS-style. It stands in for LPIPS's
    # perceptual term where LPIPS(vgg) weights are absent (always, on the offline cpu machine): MSE
    # alone converges to correct geometry but leaves renders soft, which SSIM punishes.
    ssim_weight: float = 0.0
    # weight of an anisotropy penalty, mean(relu(log(s_max / s_min) - log(aniso_ratio))) on the uncapped
    # scales. Two or three views leave thin needles unpunished (they tile the source views and the one
    # novel view; median aspect 50-200 in models trained without it), which look like streaks from elsewhere.
    aniso_weight: float = 0.0
    aniso_ratio: float = 4.0
    ckpt_every: int = 10
    keep_checkpoints: int = 2
    val_ratio: float = 0.1  # finetune: share of episodes held out (compare uses the same split)
    frame_stride: int = 4
    render_views: int = 0  # views rendered per sample (0 = all); at least one is held out
    seed: int = 0
    # the named loss recipe (RECIPES). Default "supervised": the recipe of every run whose meta predates the
    # field, so old metas read back as what they were; the CLI picks "paper" for new runs.
    recipe: str = "supervised"

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise BadInputError(f"TrainConfig.stage={self.stage!r}: expected one of {STAGES}")
        for name in recipe_overrides(self.recipe, self.stage):
            if getattr(self, name) != 0:
                raise BadInputError(
                    f"{getattr(self, name)}: the {self.recipe} recipe has {_ZERO_WHY[name]} at {self.stage} "
                    "(RGB alone at pretrain, L_rgb + alpha * L_depth at finetune); use recipe 'supervised' for it",
                    field=name,
                )
        for name in ("steps", "batch_size", "ckpt_every", "keep_checkpoints", "frame_stride"):
            if getattr(self, name) < 1:
                raise BadInputError(f"expected >= 1, got {getattr(self, name)}", field=name)
        for name in (
            "lr",
            "alpha_depth",
            "pose_weight",
            "lpips_weight",
            "ssim_weight",
            "aniso_weight",
            "weight_decay",
            "warmup_steps",
        ):
            if getattr(self, name) < 0:
                raise BadInputError(f"expected >= 0, got {getattr(self, name)}", field=name)
        if self.aniso_ratio < 1:
            raise BadInputError(f"expected >= 1, got {self.aniso_ratio}", field="aniso_ratio")
        if not 0 <= self.val_ratio < 1:
            raise BadInputError(f"expected in [0, 1), got {self.val_ratio}", field="val_ratio")


register_presets(
    TrainConfig,
    {
        "tiny": TrainConfig(),
        # rasterizing dominates a CPU step (~2 M pixel-Gaussian pairs/s each way): render 3 views per sample
        "cpu": TrainConfig(
            steps=3000, batch_size=2, warmup_steps=125, ckpt_every=100, render_views=3, alpha_depth=0.5
        ),
        "paper": TrainConfig(steps=18751, batch_size=16, warmup_steps=125, ckpt_every=1000),
    },
)


def run_recipe(run_dir: str | Path) -> str | None:
    """The recipe an existing run directory was started with (None: no run there yet), so rerunning a
    command without naming a recipe resumes the run as it began; runs older than the field: "supervised"."""
    run_dir = Path(run_dir)
    meta = None
    if StepCheckpoints(run_dir, RECON_STEPS).latest() is not None:
        meta = ckpt.read_meta(run_dir)
    elif (run_dir / "run.json").is_file():
        try:
            meta = json.loads((run_dir / "run.json").read_text())
        except ValueError:
            meta = None
    if meta is None:
        return None
    return str((meta.get("train") or {}).get("recipe", "supervised"))


# --------------------------------------------------------------------------------------------------
# rendering and loss
# --------------------------------------------------------------------------------------------------


def render(gaussians: Gaussians, K: Tensor, cam0_from_cam: Tensor, cfg: ReconConfig):
    """Pixel-aligned cam0-frame Gaussians (B, V, H, W) -> RenderOutput at (B, R) cameras."""
    cams = Camera(K=K, world_from_cam=cam0_from_cam, width=cfg.image_width, height=cfg.image_height)
    return rasterize(gaussians, cams, cfg.image_width, cfg.image_height, near=cfg.near, far=cfg.far)


def pose_error(pred: Tensor, gt: Tensor) -> tuple[Tensor, Tensor]:
    """Mean rotation-matrix L1 and translation L2 (metres) between (B, V, 4, 4) poses."""
    rot = (pred[..., :3, :3] - gt[..., :3, :3]).abs().mean()
    trans = (pred[..., :3, 3] - gt[..., :3, 3]).norm(dim=-1).mean()
    return rot, trans


def compute_loss(
    model: ReconModel, batch: ReconBatch, tcfg: TrainConfig, lpips: Lpips | None = None
) -> tuple[Tensor, dict[str, float]]:
    cfg = model.cfg
    g = model(batch.context_rgb, batch.context_K)
    out = render(g, batch.render_K, batch.render_cam0_from_cam, cfg)
    pred = out.rgb.permute(0, 1, 4, 2, 3)  # (B, R, 3, H, W)
    gt = batch.render_rgb
    l_rgb = ((pred - gt) ** 2).mean()
    loss = l_rgb
    logs: dict[str, float] = {"l_rgb": l_rgb.item()}
    valid = (batch.render_depth > 0) & (out.alpha.detach() > 0.5)
    if valid.any():
        l_depth = (out.depth - batch.render_depth).abs()[valid].mean()
    else:
        l_depth = out.depth.sum() * 0.0
    logs["l_depth"] = l_depth.item()
    if tcfg.alpha_depth > 0:
        loss = loss + tcfg.alpha_depth * l_depth
    rot, trans = pose_error(g.meta["cam0_from_cam"][:, 1:], batch.context_cam0_from_cam[:, 1:])
    logs["pose_rot"], logs["pose_trans_m"] = rot.item(), trans.item()
    if tcfg.pose_weight > 0 and cfg.other_views == "pose_depth":
        loss = loss + tcfg.pose_weight * (rot + trans)
    if lpips is not None and tcfg.lpips_weight > 0:
        l_lp = lpips(pred.clamp(0, 1).flatten(0, 1), gt.flatten(0, 1)).mean()
        loss = loss + tcfg.lpips_weight * l_lp
        logs["l_lpips"] = l_lp.item()
    if tcfg.ssim_weight > 0:
        l_ssim = 1.0 - ssim(pred.clamp(0, 1), gt).mean()
        loss = loss + tcfg.ssim_weight * l_ssim
        logs["l_ssim"] = l_ssim.item()
    if tcfg.aniso_weight > 0:
        s = g.meta["scales_uncapped"].clamp_min(1e-12).log()
        l_aniso = F.relu(s.max(-1).values - s.min(-1).values - math.log(tcfg.aniso_ratio)).mean()
        loss = loss + tcfg.aniso_weight * l_aniso
        logs["l_aniso"] = l_aniso.item()
    with torch.no_grad():
        p = psnr(pred.detach(), gt)
        nh = batch.num_heldout
        if p.shape[1] > nh:
            logs["psnr_context"] = float(p[:, : p.shape[1] - nh].mean())
        if nh:
            logs["psnr_heldout"] = float(p[:, -nh:].mean())
        logs["alpha_mean"] = float(out.alpha.mean())
    logs["loss"] = loss.item()
    return loss, logs


# --------------------------------------------------------------------------------------------------
# the loop
# --------------------------------------------------------------------------------------------------


def _schedule(tcfg: TrainConfig):
    """Warm-up to full lr on step warmup_steps (ramp over warmup_steps + 1), cosine down to min_lr_ratio."""
    return warmup_cosine(
        tcfg.warmup_steps, tcfg.steps, floor=tcfg.min_lr_ratio, ramp_steps=tcfg.warmup_steps + 1
    )


def train(
    run_dir: str | Path,
    tcfg: TrainConfig,
    batches,
    model_cfg: ReconConfig | None = None,
    init: str | Path | None = None,
    device: str = "auto",
    progress: bool = True,
    extra_meta: dict[str, Any] | None = None,
    init_overrides: dict[str, Any] | None = None,
    lpips_weights: str | Path | None = None,
) -> dict[str, Any]:
    """Train into `run_dir`, resuming from its latest checkpoint when there is one.

    A fresh run starts from `init` (a checkpoint, for finetuning) or from `model_cfg` (pretraining).
    `init_overrides` changes config fields of `init` that leave its weights valid (e.g. scale_cap).
    `lpips_weights`: LPIPS backbone file for the lpips_weight term (gaudp.recon.perceptual; else torch
    hub's cache, else the term is off and the meta says why).
    `batches` has `.sample(batch_size, generator) -> ReconBatch`. Returns the final summary.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    dev = resolve_device(device)
    torch.manual_seed(tcfg.seed)
    gen = torch.Generator().manual_seed(tcfg.seed)
    state = None
    meta_path = run_dir / "run.json"
    last_good = StepCheckpoints(run_dir, RECON_STEPS).latest()
    if last_good is not None:
        loaded = ckpt.load_checkpoint(run_dir, device=dev, with_state=True)
        model, state = loaded.model, loaded.state
        old = from_dict(TrainConfig, loaded.meta["train"])
        if replace(old, steps=tcfg.steps, ckpt_every=tcfg.ckpt_every) != tcfg:
            raise MismatchError(
                f"{run_dir}: resuming a run made with other training settings "
                f"(only --steps/--ckpt-every may change); use a new --out"
            )
    elif init is not None:
        model = ckpt.load_checkpoint(init, device=dev).model
        if init_overrides:
            changed = ReconModel(replace(model.cfg, **init_overrides)).to(dev)
            changed.load_state_dict(model.state_dict())
            model = changed
    elif model_cfg is not None:
        model = ReconModel(model_cfg).to(dev)
    else:
        raise BadInputError("train: need --init CKPT or a model preset")
    if model_cfg is not None and init is None and model.cfg != model_cfg and state is not None:
        raise MismatchError(f"{run_dir}: holds a model of another config; use a new --out")
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, betas=(0.9, 0.95), weight_decay=tcfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _schedule(tcfg))
    step = 0
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        sched.lr_lambdas[0] = _schedule(tcfg)
        gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        step = int(state["step"])
    metrics = MetricsLog(run_dir / "metrics.jsonl")
    metrics.resume_at(step)
    lp, status = (
        load_lpips(dev, lpips_weights) if tcfg.lpips_weight > 0 else (None, lpips_status(lpips_weights))
    )
    meta = {
        "train": to_dict(tcfg),
        "stage": tcfg.stage,
        "recipe": tcfg.recipe,
        "init": str(init) if init else None,
        "lpips": {"used": lp is not None, "reason": status.reason},
        **(extra_meta or {}),
    }
    if not meta_path.exists():
        atomic_write_json(meta_path, {**meta, "model": to_dict(model.cfg), "device": str(dev)})

    def save(at: int) -> Path:
        st = {
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "generator": gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "step": at,
        }
        return ckpt.save_step(run_dir, model, {**meta, "step": at}, st, tcfg.keep_checkpoints)

    from tqdm.auto import tqdm

    bar = tqdm(total=tcfg.steps, initial=step, desc=f"recon {tcfg.stage}", disable=not progress)
    last: dict[str, float] = {}
    stop = StopBetweenSteps()  # Ctrl-C / SIGTERM: checkpoint the step it is on and stop
    try:
        while step < tcfg.steps:
            t0 = time.perf_counter()
            batch = batches.sample(tcfg.batch_size, gen).select_render(tcfg.render_views, gen).to(dev)
            loss, logs = compute_loss(model, batch, tcfg, lp)
            check_finite_loss(logs["loss"], step=step + 1, run_dir=run_dir, last_good=last_good)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip_norm)
            opt.step()
            sched.step()
            step += 1
            last = {
                "step": step,
                **logs,
                "grad_norm": float(gnorm),
                "lr": opt.param_groups[0]["lr"],
                "views": batch.num_context,
                "sec": time.perf_counter() - t0,
            }
            metrics.append(last)
            bar.update(1)
            bar.set_postfix(loss=f"{logs['loss']:.4f}", psnr=f"{logs.get('psnr_heldout', float('nan')):.1f}")
            if stop.checkpoint_due(step, tcfg.ckpt_every, tcfg.steps):
                last_good = save(step)
            stop.stop_if_asked(run_dir, step, tcfg.steps, last_good)
    finally:
        stop.restore()
        bar.close()
    final = run_dir / "final.ckpt"
    ckpt.save_checkpoint(final, model, {**meta, "step": step})
    summary = {"run_dir": str(run_dir), "final": str(final), "step": step, "last": last}
    atomic_write_json(run_dir / "summary.json", summary)
    return summary
