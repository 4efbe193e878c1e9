"""Slim a trained reconstructor for policy-time speed: distil its Gaussian heads into narrower ones.

GauDP runs the reconstructor on every observation frame, so its latency is the policy's overhead over
DP. The heads are the part that can shrink without retraining the trunk: they work at full
resolution, and on CPU mkldnn's convolutions cost about as much at 24 or 32 channels as at 32 (its
blocking is 8/16-wide) but less than half at 16. The student copies the teacher's trunk (encoder,
decoder, pose head) and freezes it, so both see the same features; only the new heads learn, to
reproduce the teacher's Gaussians (see `head_loss`). A short `train-recon finetune` of the slim model afterwards
closes the remaining render gap with the real losses.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch

from gaudp.config import from_dict, register_presets, to_dict
from gaudp.errors import BadInputError, MismatchError
from gaudp.io import atomic_write_json
from gaudp.recon import checkpoint as ckpt
from gaudp.recon.model import ReconModel
from gaudp.training import (
    RECON_STEPS,
    MetricsLog,
    StepCheckpoints,
    StopBetweenSteps,
    check_finite_loss,
    resolve_device,
    warmup_cosine,
)


@dataclass
class SlimConfig:
    head_channels: int = 16
    steps: int = 20
    batch_size: int = 4
    lr: float = 1e-3
    warmup_steps: int = 5
    ckpt_every: int = 10
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("head_channels", "steps", "batch_size", "ckpt_every"):
            if getattr(self, name) < 1:
                raise BadInputError(f"expected >= 1, got {getattr(self, name)}", field=name)
        if self.lr <= 0:
            raise BadInputError(f"expected > 0, got {self.lr}", field="lr")
        if self.warmup_steps < 0:
            raise BadInputError(f"expected >= 0, got {self.warmup_steps}", field="warmup_steps")


register_presets(
    SlimConfig,
    {
        "tiny": SlimConfig(),
        "cpu": SlimConfig(steps=2000, batch_size=8, warmup_steps=50, ckpt_every=250),
        "paper": SlimConfig(head_channels=16, steps=5000, batch_size=16, warmup_steps=100, ckpt_every=500),
    },
)

_HEADS = ("head0.", "head1.")


def _is_head(name: str) -> bool:
    return name.startswith(_HEADS)


def slim_student(teacher: ReconModel, head_channels: int) -> ReconModel:
    """A model with `head_channels`-wide heads (fresh, at the usual initial bias) and the teacher's trunk."""
    if head_channels >= teacher.cfg.head_channels:
        raise BadInputError(
            f"{head_channels}: must be below the teacher's {teacher.cfg.head_channels}", field="head_channels"
        )
    student = ReconModel(replace(teacher.cfg, head_channels=head_channels))
    trunk = {k: v for k, v in teacher.state_dict().items() if not _is_head(k)}
    missing, unexpected = student.load_state_dict(trunk, strict=False)
    if unexpected or any(not _is_head(k) for k in missing):
        raise MismatchError("slim: the teacher's trunk does not fit the student")
    return student.to(next(teacher.parameters()).device)


def head_loss(
    teacher: ReconModel, student: ReconModel, images: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, dict[str, float]]:
    """L1 between the student's and the teacher's Gaussians on the shared (frozen) features, in the
    quantities GauDP's grid carries: log depth, opacity, log scale, rotation (1 - |<q, q'>|), colour.
    Raw maps would be the wrong target: saturated logits (opacity, colour) differ by units without any
    visible effect and swamp the loss."""
    with torch.no_grad():
        f, last = teacher.features(images, K)
        t = teacher.gaussians_from_raw(images, K, *teacher.heads(f, images), last)
    s = student.gaussians_from_raw(images, K, *student.heads(f, images), last)
    terms = {
        "l_log_depth": (s.meta["depth"].clamp_min(1e-4).log() - t.meta["depth"].clamp_min(1e-4).log())
        .abs()
        .mean(),
        "l_opacity": (s.opacities - t.opacities).abs().mean(),
        "l_log_scale": (s.scales.log() - t.scales.log()).abs().mean(),
        "l_rotation": (1 - (s.quats * t.quats).sum(-1).abs()).mean(),
        "l_color": (s.colors - t.colors).abs().mean(),
    }
    loss = sum(terms.values())
    logs = {k: v.item() for k, v in terms.items()}
    logs["depth_err_m"] = float(
        (s.meta["depth"].detach() - t.meta["depth"]).abs().median()
    )  # what the policy would lose
    return loss, logs


def distill_heads(
    run_dir: str | Path,
    teacher_path: str | Path,
    batches,
    cfg: SlimConfig,
    device: str = "auto",
    progress: bool = True,
    extra_meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Distil `teacher_path`'s heads into `cfg.head_channels`-wide ones, into `run_dir` (resumes there).

    `batches.sample(batch_size, generator)` gives ReconBatches; only their context images are used.
    Writes step checkpoints and final.ckpt, an ordinary reconstructor checkpoint.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    dev = resolve_device(device)
    teacher = ckpt.load_checkpoint(teacher_path, device=dev).model.eval()
    for p in teacher.parameters():
        p.requires_grad_(False)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    meta = {"stage": "slim", "slim": to_dict(cfg), "teacher": str(teacher_path), **(extra_meta or {})}
    state, step = None, 0
    last_good = StepCheckpoints(run_dir, RECON_STEPS).latest()
    if last_good is not None:
        loaded = ckpt.load_checkpoint(run_dir, device=dev, with_state=True)
        student, state = loaded.model, loaded.state
        old = from_dict(SlimConfig, loaded.meta["slim"])
        if replace(old, steps=cfg.steps, ckpt_every=cfg.ckpt_every) != cfg:
            raise MismatchError(f"{run_dir}: resuming a slim run made with other settings; use a new --out")
    else:
        student = slim_student(teacher, cfg.head_channels)
    heads = [p for n, p in student.named_parameters() if _is_head(n)]
    for n, p in student.named_parameters():
        p.requires_grad_(_is_head(n))
    opt = torch.optim.AdamW(heads, lr=cfg.lr, weight_decay=0.0)
    # the reconstructor loops' ramp (full lr first on step warmup_steps), cosine down to 0.05 x lr
    schedule = warmup_cosine(cfg.warmup_steps, cfg.steps, floor=0.05, ramp_steps=cfg.warmup_steps + 1)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, schedule)
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
        step = int(state["step"])
    metrics = MetricsLog(run_dir / "metrics.jsonl")
    metrics.resume_at(step)  # lines past the checkpoint this run resumes from
    student.train()
    from tqdm.auto import tqdm

    bar = tqdm(total=cfg.steps, initial=step, desc="recon slim", disable=not progress)
    last: dict[str, float] = {}
    stop = StopBetweenSteps()  # Ctrl-C / SIGTERM: checkpoint the step it is on and stop
    try:
        while step < cfg.steps:
            t0 = time.perf_counter()
            batch = batches.sample(cfg.batch_size, gen).to(dev)
            loss, logs = head_loss(
                teacher, student, batch.context_rgb, batch.context_K.to(batch.context_rgb.dtype)
            )
            value = loss.item()
            check_finite_loss(value, step=step + 1, run_dir=run_dir, last_good=last_good)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            last = {
                "step": step,
                "loss": value,
                **logs,
                "lr": opt.param_groups[0]["lr"],
                "sec": time.perf_counter() - t0,
            }
            metrics.append(last)
            bar.update(1)
            bar.set_postfix(loss=f"{last['loss']:.4f}", depth_mm=f"{1e3 * logs['depth_err_m']:.1f}")
            if stop.checkpoint_due(step, cfg.ckpt_every, cfg.steps):
                st = {
                    "optimizer": opt.state_dict(),
                    "scheduler": sched.state_dict(),
                    "generator": gen.get_state(),
                    "step": step,
                }
                last_good = ckpt.save_step(run_dir, student, {**meta, "step": step}, st, keep=2)
            stop.stop_if_asked(run_dir, step, cfg.steps, last_good)
    finally:
        stop.restore()
        bar.close()
    final = run_dir / "final.ckpt"
    ckpt.save_checkpoint(final, student, {**meta, "step": step})
    summary = {
        "run_dir": str(run_dir),
        "final": str(final),
        "step": step,
        "last": last,
        "head_channels": {"teacher": teacher.cfg.head_channels, "student": student.cfg.head_channels},
        "num_parameters": {"teacher": teacher.num_parameters(), "student": student.num_parameters()},
    }
    atomic_write_json(run_dir / "summary.json", summary)
    return summary
