"""One trainer for every policy: AdamW, warm-up + cosine LR, EMA, exact resume, metrics JSONL, tqdm, DDP.

Run directory: config.json (policy + train config + task), metrics.jsonl (one line per step),
summary.json (human-readable state), checkpoints/step_XXXXXXXX/ + checkpoints/latest.json
(gaudp.training: schedule, metrics log, step checkpoints, the NaN/Inf stop and devices are shared with the
reconstructor's loops).
Exact resume: batch order is a pure function of (seed, epoch) and every step's diffusion noise comes
from a generator seeded by (seed, step, rank), so a resumed run repeats the uninterrupted one.
Multi-process: launch under `torchrun` (or init a process group yourself); gloo on CPU, NCCL on CUDA.
`batch_size` is per process. Rank 0 writes; a NaN/Inf loss stops every rank before the update.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Dataset, default_collate

from gaudp.config import current_names, from_dict, register_presets, renamed_fields, to_dict
from gaudp.errors import BadInputError, CorruptArtifactError, MismatchError
from gaudp.io import atomic_write_json
from gaudp.policy.cache import CACHE_FILE, DerivedInputCache, needs_cache, remove_cache_files
from gaudp.policy.checkpoint import (
    EMA_FILE,
    MODEL_FILE,
    TRAIN_STATE_FILE,
    _load_tensors,
    load_policy_state,
    make_meta,
    read_meta,
    resolve_checkpoint,
    save_checkpoint,
)
from gaudp.policy.ema import EMA
from gaudp.policy.policy import PolicyBase, count_parameters
from gaudp.training import (
    POLICY_STEPS,
    MetricsLog,
    StepCheckpoints,
    StopBetweenSteps,
    TrainingDivergedError,
    check_finite_loss,
    resolve_device,
    warmup_cosine,
)
from gaudp.types import ACTION, OBS_STATE

__all__ = [
    "TrainConfig",
    "TrainResult",
    "TrainingDivergedError",
    "load_train_config",
    "resolve_device",
    "train",
]


@renamed_fields(max_steps="steps", checkpoint_every="ckpt_every")  # as saved run configs spell them
@dataclass
class TrainConfig:
    """Optimisation settings (Diffusion Policy's recipe; the paper: batch 32, lr 1e-4, warm-up + cosine).

    steps wins when > 0; otherwise epochs * (windows // (batch_size * world_size)).
    """

    batch_size: int = 32
    steps: int = 0
    epochs: int = 100
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    eps: float = 1e-8
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    ema_power: float = 0.75
    ema_max: float = 0.9999
    grad_clip_norm: float = 0.0  # 0 = off (Diffusion Policy does not clip)
    ckpt_every: int = 1000
    keep_checkpoints: int = 2
    normalizer_batches: int = 4
    num_workers: int = 0
    # GauDP grids / DP3 clouds once per frame, kept on disk until the run ends (gaudp.policy.cache)
    cache_derived_inputs: bool = True

    def __post_init__(self) -> None:
        self.betas = tuple(float(b) for b in self.betas)
        for name in ("batch_size", "ckpt_every", "keep_checkpoints"):
            if getattr(self, name) < 1:
                raise BadInputError(f"expected >= 1, got {getattr(self, name)}", field=name)
        if not self.lr > 0:
            raise BadInputError(f"expected a positive learning rate, got {self.lr}", field="lr")
        if self.steps <= 0 and self.epochs <= 0:
            raise BadInputError(
                f"set steps > 0 or epochs > 0 (got {self.steps} and {self.epochs})", field="steps"
            )


register_presets(
    TrainConfig,
    {
        "tiny": TrainConfig(batch_size=4, steps=8, warmup_steps=2, ckpt_every=4, normalizer_batches=1),
        # Measured here: at lr 1e-4 (the paper's, for 100 epochs) 4k steps left DP at loss 0.075 and 1/50
        # LiftBarrier successes; 1e-3 with a short warm-up reached 0.009 and 5/5 by step 5.5k of 8k.
        "cpu": TrainConfig(batch_size=32, steps=8_000, lr=1e-3, warmup_steps=300, ckpt_every=500),
        "paper": TrainConfig(batch_size=32, epochs=100, warmup_steps=500, ckpt_every=2000),
    },
)


@dataclass
class TrainResult:
    run_dir: Path
    step: int
    last_loss: float
    checkpoint: Path | None
    metrics: list[dict[str, Any]] = field(default_factory=list)


def _step_generator(seed: int, step: int, rank: int) -> torch.Generator:
    return torch.Generator().manual_seed((seed * 1_000_003 + step * 4_099 + rank * 17 + 1) % (2**63 - 1))


def _epoch_batches(n: int, bs: int, world: int, rank: int, seed: int, epoch: int) -> list[list[int]]:
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed * 7_919 + epoch)).tolist()
    per_step = bs * world
    return [perm[s * per_step + rank * bs : s * per_step + (rank + 1) * bs] for s in range(n // per_step)]


def _to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


def _dist_setup(device: torch.device) -> tuple[int, int, int, bool]:
    """(rank, world, local_rank, created): joins torchrun's group when WORLD_SIZE > 1."""
    if dist.is_available() and dist.is_initialized():
        return (
            dist.get_rank(),
            dist.get_world_size(),
            int(os.environ.get("LOCAL_RANK", dist.get_rank())),
            False,
        )
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        return dist.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0")), True
    return 0, 1, 0, False


def train(
    policy: PolicyBase,
    dataset: Dataset,
    cfg: TrainConfig,
    run_dir: str | os.PathLike,
    *,
    seed: int = 0,
    device: str | torch.device = "auto",
    resume: bool = True,
    task: str = "",
    recon: dict | None = None,
    progress: bool = True,
    data_meta: dict | None = None,
) -> TrainResult:
    """Train `policy` on a Dataset of batch dicts (gaudp.types keys); resumes if run_dir has a checkpoint.

    data_meta (store path, render profile, training seeds) goes into every checkpoint's meta so that
    evaluation can use the same render profile and warn when its seeds overlap the training seeds.
    """
    from tqdm.auto import tqdm

    dev = resolve_device(device)
    rank, world, local_rank, created_group = _dist_setup(dev)
    if dev.type == "cuda" and world > 1:
        dev = torch.device("cuda", local_rank)
    run_dir = Path(run_dir)
    n = len(dataset)
    per_step = cfg.batch_size * world
    if n < per_step:
        raise BadInputError(f"dataset: {n} windows, fewer than batch_size x processes = {per_step}")
    steps_per_epoch = n // per_step
    max_steps = cfg.steps if cfg.steps > 0 else cfg.epochs * steps_per_epoch
    torch.manual_seed(seed)

    run_config = json.loads(
        json.dumps(
            {
                "policy": to_dict(policy.cfg),
                "train": to_dict(cfg),
                "task": task,
                "seed": seed,
                "world_size": world,
                "recon": recon,
            }
        )
    )
    existing = resolve_checkpoint(run_dir) if resume else None
    if rank == 0:
        _write_run_config(run_dir, run_config, resume=existing is not None)

    policy.to(dev)
    finished = existing is not None and int(read_meta(existing).get("step", 0)) >= max_steps
    if cfg.cache_derived_inputs and needs_cache(policy) and not finished:  # a finished run needs no cache
        # rank 0 alone keeps the file: other ranks derive their own (no rank reads a file another replaces)
        dataset = DerivedInputCache(
            dataset,
            policy,
            progress=progress and rank == 0,
            cache_file=run_dir / CACHE_FILE if rank == 0 else None,
        )
    start_step = 0
    if existing is not None:
        load_policy_state(policy, _load_tensors(existing / MODEL_FILE), existing)
        policy.to(dev)
    else:
        _fit_normalizer(policy, dataset, cfg, seed)
    trainable = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(trainable, lr=cfg.lr, betas=cfg.betas, eps=cfg.eps, weight_decay=cfg.weight_decay)
    # a short run (--steps below the preset's warm-up) warms up over its first tenth instead
    warmup = min(cfg.warmup_steps, max(1, max_steps // 10))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, warmup_cosine(warmup, max_steps))  # cosine down to 0
    ema = EMA(policy, cfg.ema_power, cfg.ema_max)
    last_good: Path | None = None
    if existing is not None:
        try:
            state = torch.load(existing / TRAIN_STATE_FILE, map_location=dev, weights_only=False)
        except Exception as e:  # noqa: BLE001 - truncated / garbled pickle or zip: one line, not a torch traceback
            raise CorruptArtifactError(
                f"{existing / TRAIN_STATE_FILE}: unreadable train state ({e})"
            ) from None
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        ema.load_state_dict(
            {k: v.to(dev) for k, v in _load_tensors(existing / EMA_FILE).items()}, state["ema_step"]
        )
        start_step, last_good = int(state["step"]), existing
    metrics = MetricsLog(run_dir / "metrics.jsonl")
    if rank == 0:  # a run killed before its first checkpoint restarts from step 0: drop its metrics too
        metrics.resume_at(start_step)

    model = policy
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            policy, device_ids=[dev.index] if dev.type == "cuda" else None
        )
    policy.train()
    bar = tqdm(
        total=max_steps,
        initial=start_step,
        disable=not progress or rank != 0,
        desc=f"train {policy.cfg.kind}",
    )
    step, last_loss, history = start_step, float("nan"), []
    t_start = time.perf_counter()
    stop = StopBetweenSteps(enabled=world == 1)  # one rank alone cannot stop a process group
    try:
        while step < max_steps:
            epoch, pos = divmod(step, steps_per_epoch)
            batches = _epoch_batches(n, cfg.batch_size, world, rank, seed, epoch)[pos:]
            loader = DataLoader(
                dataset, batch_sampler=batches, num_workers=cfg.num_workers, collate_fn=default_collate
            )
            # a step's clocks run from the end of the step before: fetching and collating its batch (and the
            # checkpoint written after the step before) are its work too, which the ledger's core-hours count
            t0, c0 = time.perf_counter(), time.process_time()
            for batch in loader:
                loss, _ = model(_to(batch, dev), _step_generator(seed, step, rank))
                check = loss.detach().clone()
                if world > 1:
                    dist.all_reduce(check)
                    check /= world
                value = check.item()
                check_finite_loss(value, step=step + 1, run_dir=run_dir, last_good=last_good)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip_norm > 0:
                    torch.nn.utils.clip_grad_norm_(trainable, cfg.grad_clip_norm)
                opt.step()
                sched.step()
                decay = ema.update(policy)
                step += 1
                last_loss = value
                rec = {
                    "step": step,
                    "epoch": epoch,
                    "loss": last_loss,
                    "lr": sched.get_last_lr()[0],
                    "ema_decay": decay,
                    "step_time_s": time.perf_counter() - t0,
                    # CPU seconds of every thread of this process in the step: the ledger's core-hours, which a
                    # wait for a busy core does not inflate as it does the step's wall time
                    "step_cpu_s": time.process_time() - c0,
                    "threads": torch.get_num_threads(),  # the cores the step held
                }
                t0, c0 = time.perf_counter(), time.process_time()
                history.append(rec)
                if rank == 0:
                    metrics.append(rec)
                bar.update(1)
                bar.set_postfix(loss=f"{last_loss:.4f}")
                if stop.checkpoint_due(step, cfg.ckpt_every, max_steps):
                    last_good = _checkpoint(
                        policy, ema, opt, sched, run_dir, step, task, recon, cfg, rank, world, data_meta
                    )
                    if rank == 0:
                        _write_summary(
                            run_dir, policy, step, max_steps, last_loss, last_good, t_start, start_step
                        )
                stop.stop_if_asked(run_dir, step, max_steps, last_good)  # after Ctrl-C or SIGTERM
                if step >= max_steps:
                    break
        if rank == 0:  # the on-disk cache serves resumes only; a finished run frees its disk
            remove_cache_files(run_dir)
    finally:
        stop.restore()
        bar.close()
        if created_group:
            dist.destroy_process_group()
    return TrainResult(run_dir, step, last_loss, last_good, history)


def _fit_normalizer(policy: PolicyBase, dataset: Dataset, cfg: TrainConfig, seed: int) -> None:
    """Every frame's state/action when the dataset lists them (WindowDataset.all_of), else a few batches."""
    g = torch.Generator().manual_seed(seed)
    k = min(len(dataset), cfg.batch_size * max(1, cfg.normalizer_batches))
    idx = torch.randperm(len(dataset), generator=g)[:k].tolist()
    chunks = [idx[i : i + cfg.batch_size] for i in range(0, len(idx), cfg.batch_size)]
    dev = next(policy.parameters()).device
    batches = [_to(default_collate([dataset[i] for i in c]), dev) for c in chunks]
    frames = None
    if hasattr(dataset, "all_of"):
        frames = {OBS_STATE: dataset.all_of(OBS_STATE), ACTION: dataset.all_of(ACTION)}
    policy.fit_normalizer(batches, frames, cfg.normalizer_batches)


def _checkpoint(
    policy, ema, opt, sched, run_dir, step, task, recon, cfg, rank, world, data_meta=None
) -> Path:
    steps = StepCheckpoints(run_dir, POLICY_STEPS)
    path = steps.path(step)
    if rank == 0:
        # the optimisation recipe travels with the weights (into exports and evaluations' results.json), so a
        # result can be told from one of another recipe without the run directory
        extra = {"world_size": world, "train_recipe": recipe_fields(to_dict(cfg)), **(data_meta or {})}
        meta = make_meta(policy, task=task, step=step, recon=recon, extra=extra)
        state = {
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "step": step,
            "ema_step": ema.step,
            "torch_rng": torch.get_rng_state(),
            "train_config": to_dict(cfg),
        }
        steps.save(
            step, lambda p: save_checkpoint(p, policy, meta, ema.state_dict(), state), cfg.keep_checkpoints
        )
    if world > 1:
        dist.barrier()
    return path


def _write_run_config(run_dir: Path, run_config: dict, resume: bool) -> None:
    path = run_dir / "config.json"
    if resume and path.exists():
        old = json.loads(path.read_text())
        for key in ("policy", "task", "seed"):
            if not _same_saved(old.get(key), run_config.get(key)):
                raise MismatchError(
                    f"{run_dir}: resuming a run whose {key} differs from this one; use a new --out"
                )
        differs = recipe_difference(old.get("train"), run_config.get("train"))
        if differs:
            raise MismatchError(f"{run_dir}: resuming a run whose {differs}; use a new --out")
        was, now = ((c.get("recon") or {}).get("weights_sha256") for c in (old, run_config))
        if was and was != now:  # the path may be the same file, overwritten by another finetune
            raise MismatchError(
                f"{run_dir}: resuming a GauDP run with other reconstructor weights than it started with; "
                "use a new --out"
            )
    atomic_write_json(path, run_config)


# TrainConfig fields a resumed run may change: how long it runs and how it saves and loads its data. Every
# other field shapes what each step computes (batch, lr, optimiser, warm-up, EMA, clipping, normaliser), so a
# run resumed under another value would be neither recipe.
_RESUME_MAY_CHANGE = (
    "steps",
    "epochs",
    "ckpt_every",
    "keep_checkpoints",
    "num_workers",
    "cache_derived_inputs",
)


def recipe_fields(train_cfg: dict | None) -> dict:
    """A saved or current `train` entry (TrainConfig as a dict), in today's field names, without the fields a
    resume may change: the optimisation recipe a run's steps follow."""
    named = current_names(TrainConfig, train_cfg or {})
    return {k: v for k, v in named.items() if k not in _RESUME_MAY_CHANGE}


def recipe_difference(saved: dict | None, current: dict | None, current_is: str = "this one's") -> str | None:
    """The first recipe field where a saved `train` entry (or recipe) and a current one differ, as
    "train.lr is 0.0001, this one's 0.001"; None when they agree. Only the saved entry's fields count: one
    it lacks was added to TrainConfig after it was saved, and that run was built without it."""
    was, now = recipe_fields(saved), recipe_fields(current)
    for key in sorted(was):
        if not _same_saved(was[key], now.get(key)):
            return f"train.{key} is {was[key]!r}, {current_is} {now.get(key)!r}"
    return None


def _same_saved(saved, current) -> bool:
    """A saved run-config entry against this run's: every field the saved one has must match, nested
    configs field by field. A field it lacks was added to the config after that run was saved, so the run
    was built without it; not comparing it lets old runs resume (a removed field still counts as a change)."""
    if isinstance(saved, dict) and isinstance(current, dict):
        return all(k in current and _same_saved(v, current[k]) for k, v in saved.items())
    return saved == current


def _write_summary(run_dir, policy, step, max_steps, loss, ckpt, t_start, start_step) -> None:
    elapsed = time.perf_counter() - t_start
    atomic_write_json(
        run_dir / "summary.json",
        {
            "policy_kind": policy.cfg.kind,
            "ablation": policy.cfg.ablation,
            "step": step,
            "max_steps": max_steps,
            "last_loss": loss,
            "checkpoint": str(ckpt),
            "trainable_parameters": count_parameters(policy, True),
            "steps_per_s_this_run": (step - start_step) / max(elapsed, 1e-9),
        },
    )


def load_train_config(d: dict) -> TrainConfig:
    """A saved run's "train" config (config.json), in either spelling of the renamed fields."""
    return from_dict(TrainConfig, d)
