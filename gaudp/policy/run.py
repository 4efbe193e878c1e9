"""Train a policy from an episode store: the glue behind `gaudp-workbench train` (store, windows, trainer)."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any

import torch

from gaudp.config import preset, with_overrides
from gaudp.errors import BadInputError, MismatchError
from gaudp.policy.config import make_policy_config
from gaudp.policy.policy import build_policy
from gaudp.policy.trainer import TrainConfig, TrainResult, train


def weights_digest(model: torch.nn.Module) -> str:
    """sha256 over a model's state (names, dtypes, shapes and bytes), in name order."""
    h = hashlib.sha256()
    for name, t in sorted(model.state_dict().items()):
        t = t.detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def split_overrides(overrides: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """{'train.lr': .., 'fusion_hidden': ..} -> ({'fusion_hidden': ..}, {'lr': ..}): policy and training keys.
    A training field given without its prefix is refused with the spelling that works."""
    from gaudp.policy.config import PolicyConfig

    policy_fields = {f.name for f in dataclasses.fields(PolicyConfig)}
    train_fields = {f.name for f in dataclasses.fields(TrainConfig)}
    for k in overrides:
        head = k.split(".", 1)[0]
        if head not in policy_fields and head in train_fields:
            raise BadInputError(f"{k!r} is a training field: write train.{k}", field="set")
    train_set = {k.removeprefix("train."): v for k, v in overrides.items() if k.startswith("train.")}
    return {k: v for k, v in overrides.items() if not k.startswith("train.")}, train_set


def overridden_policy_config(
    kind: str, preset_name: str, num_arms: int, ablation: str, overrides: dict[str, Any]
):
    """`make_policy_config` with the policy keys of `overrides` applied (the training keys are left out);
    the fields a flag or the store decides (kind, ablation, arm count and width) cannot be overridden."""
    policy_set, _ = split_overrides(overrides)
    cfg = make_policy_config(kind, preset_name, num_arms, ablation)
    return with_overrides(cfg, policy_set, frozen=("kind", "ablation", "num_arms", "arm_dim"))


def resolved_train_config(
    preset_name: str,
    *,
    steps: int | None = None,
    batch_size: int | None = None,
    lr: float | None = None,
    warmup_steps: int | None = None,
    train_set: dict[str, Any] | None = None,
) -> TrainConfig:
    """The TrainConfig a training runs: the preset's, then the flags given, then the `--set train.*` keys
    (`train_set`, prefix removed); a field given both ways is refused. The experiment runner resolves a plan's
    recipe with it too, so a plan and its trainings cannot disagree on what the recipe is."""
    train_set = train_set or {}
    given = (("steps", steps), ("batch_size", batch_size), ("lr", lr), ("warmup_steps", warmup_steps))
    flags = {k: v for k, v in given if v is not None}
    both = sorted(flags.keys() & train_set.keys())
    if both:
        raise BadInputError(
            f"train.{both[0]} is given by its own flag and by --set; give it once", field="set"
        )
    tcfg = dataclasses.replace(preset(TrainConfig, preset_name), **flags)
    return with_overrides(tcfg, train_set, prefix="train.")


def default_run_dir(task: str, kind: str, ablation: str, preset_name: str) -> Path:
    # kind_ablation, not the variant's path component (kind-ablation): existing default runs resume
    suffix = "" if ablation == "none" else f"_{ablation}"
    return Path("runs") / "policy" / f"{task}_{kind}{suffix}_{preset_name}"


def train_from_store(
    kind: str,
    task: str,
    data: str | Path,
    *,
    ablation: str = "none",
    recon: str | Path | None = None,
    preset_name: str = "cpu",
    device: str = "auto",
    out: str | Path | None = None,
    seed: int = 0,
    steps: int | None = None,
    batch_size: int | None = None,
    lr: float | None = None,
    warmup_steps: int | None = None,
    resume: bool = True,
    progress: bool = True,
    overrides: dict[str, Any] | None = None,
) -> TrainResult:
    """Build the `kind` policy for the store's task and train it.

    overrides: dotted config paths and their values (`gaudp.config.parse_overrides`), for probes the flags do
    not cover: 'fusion_hidden' or 'unet.down_dims' set the policy config, 'train.weight_decay' the training
    config. Both are recorded in the run's config.json; a resume whose policy differs is refused (so an
    export carries the architecture it was trained with), and so is one whose optimisation differs (batch,
    lr, warm-up, ...: the run would follow neither recipe); its length and save cadence may change.
    """
    from gaudp.data import EpisodeStore, WindowDataset

    for name, v in (("steps", steps), ("batch_size", batch_size)):
        if v is not None and v < 1:
            raise BadInputError(f"expected a positive number, got {v}", field=name)
    if lr is not None and not lr > 0:
        raise BadInputError(f"expected a positive learning rate, got {lr}", field="lr")
    if warmup_steps is not None and warmup_steps < 0:
        raise BadInputError(f"expected 0 or more steps, got {warmup_steps}", field="warmup_steps")
    store = EpisodeStore.open(data)
    if store.spec.task != task:
        raise MismatchError(f"{data}: the store holds task {store.spec.task!r}, not {task!r}", field="data")
    train_set = split_overrides(overrides or {})[1]
    cfg = overridden_policy_config(kind, preset_name, store.spec.num_arms, ablation, overrides or {})
    dataset = WindowDataset(
        store, cfg.n_obs_steps, cfg.horizon, image_size=cfg.image_size, extra_keys=cfg.variant.extra_keys
    )
    reconstructor, recon_meta = None, None
    if cfg.uses_gaussians:
        if recon is None:
            raise BadInputError(
                "GauDP needs a reconstructor checkpoint (from `gaudp-workbench train-recon`)", field="recon"
            )
        from gaudp.recon.checkpoint import load_checkpoint

        loaded = load_checkpoint(recon)
        reconstructor = loaded.model
        recon_meta = {
            "path": str(Path(recon).resolve()),
            "kind": loaded.meta.get("kind"),
            "weights_sha256": weights_digest(reconstructor),  # a resume refuses other weights
        }
    torch.manual_seed(seed)  # --seed fixes the initial weights too, not only batches and noise
    policy = build_policy(cfg, reconstructor)
    tcfg = resolved_train_config(
        preset_name, steps=steps, batch_size=batch_size, lr=lr, warmup_steps=warmup_steps, train_set=train_set
    )
    run_dir = Path(out) if out is not None else default_run_dir(task, kind, ablation, preset_name)
    return train(
        policy,
        dataset,
        tcfg,
        run_dir,
        seed=seed,
        device=device,
        resume=resume,
        task=task,
        recon=recon_meta,
        progress=progress,
        data_meta={
            "data": str(Path(data).resolve()),
            "profile": store.spec.profile,
            "train_seeds": sorted(store.tried_seeds()),  # every seed the expert ran on for this store
        },
    )
