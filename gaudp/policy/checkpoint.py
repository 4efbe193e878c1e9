"""Policy checkpoints: a directory of safetensors weights + EMA weights + meta.json (+ train state).

meta.json carries the format version, package versions, the full policy config, task id, arm count,
image size, policy kind/ablation and the reconstructor it was trained with, so that loading it for
another task, arm count, image size or kind fails with one clear line instead of a shape error.
The frozen reconstructor's weights are never stored here (it has its own checkpoint).
Writes go to a temp directory that is renamed into place; a training run then swaps its `latest.json`
marker atomically (gaudp.training.checkpoints).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from gaudp.config import from_dict, to_dict
from gaudp.errors import CorruptArtifactError, MismatchError
from gaudp.export import expand
from gaudp.io import atomic_path, atomic_write_json, package_versions
from gaudp.policy.config import PolicyConfig
from gaudp.policy.policy import PolicyBase, build_policy
from gaudp.training.checkpoints import POLICY_STEPS, read_marker

# 2: meta records the variant's dispatch_frame; format-1 GauDPs dispatched in view 0's frame.
# 3: meta records the action head (diffusion | dense): code that reads at most 2 knows no dense policy.
FORMAT_VERSION = 3
ARTIFACT_KIND = "gaudp.policy"
MODEL_FILE, EMA_FILE, META_FILE, TRAIN_STATE_FILE, LATEST_FILE = (
    "model.safetensors",
    "ema.safetensors",
    "meta.json",
    "train_state.pt",
    POLICY_STEPS.marker,
)


def policy_state(policy: PolicyBase) -> dict[str, torch.Tensor]:
    """The policy's own tensors (weights and normaliser), without the frozen reconstructor."""
    return {
        k: v.detach().cpu().contiguous()
        for k, v in policy.state_dict().items()
        if not k.startswith("reconstructor.")
    }


def make_meta(
    policy: PolicyBase, *, task: str = "", step: int = 0, recon: dict | None = None, extra: dict | None = None
) -> dict[str, Any]:
    cfg = policy.cfg
    return {
        "format_version": FORMAT_VERSION,
        "artifact": ARTIFACT_KIND,
        "policy_kind": cfg.kind,
        "ablation": cfg.ablation,
        "dispatch_frame": cfg.variant.frame,
        "action_head": cfg.head,
        "task": task,
        "num_arms": cfg.num_arms,
        "image_size": list(cfg.image_size),
        "step": step,
        "config": to_dict(cfg),
        "recon": recon,
        "package_versions": package_versions(),
        **(extra or {}),
    }


def save_checkpoint(
    ckpt_dir: str | os.PathLike,
    policy: PolicyBase,
    meta: dict[str, Any],
    ema_state: dict[str, torch.Tensor] | None = None,
    train_state: dict[str, Any] | None = None,
    tensors: dict[str, torch.Tensor] | None = None,
) -> Path:
    """Write one checkpoint directory atomically (temp dir + rename). `tensors` replaces the policy's
    own state (gaudp.export writes compacted EMA weights this way)."""
    ckpt_dir = Path(ckpt_dir)
    ckpt_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = ckpt_dir.with_name(f".{ckpt_dir.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    header = {"format_version": str(FORMAT_VERSION), "policy_kind": policy.cfg.kind}
    save_file(policy_state(policy) if tensors is None else tensors, str(tmp / MODEL_FILE), metadata=header)
    if ema_state is not None:
        save_file(
            {k: v.detach().cpu().contiguous() for k, v in ema_state.items()},
            str(tmp / EMA_FILE),
            metadata=header,
        )
    if train_state is not None:
        with atomic_path(tmp / TRAIN_STATE_FILE) as p:
            torch.save(train_state, p)
    atomic_write_json(tmp / META_FILE, meta)
    for f in tmp.iterdir():
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    if ckpt_dir.exists():
        shutil.rmtree(ckpt_dir)
    os.replace(tmp, ckpt_dir)
    return ckpt_dir


def resolve_checkpoint(path: str | os.PathLike) -> Path | None:
    """A checkpoint dir, a run dir or a checkpoints/ dir -> the checkpoint directory (None if none yet)."""
    path = Path(path)
    if (path / META_FILE).exists():
        return path
    for base in (path / POLICY_STEPS.subdir, path):
        name = read_marker(base / LATEST_FILE)
        if name is not None:
            if not (base / name / META_FILE).exists():
                raise CorruptArtifactError(
                    f"{base / LATEST_FILE}: points at {name!r}, which has no {META_FILE}"
                )
            return base / name
    return None


def read_meta(ckpt_dir: Path) -> dict[str, Any]:
    try:
        meta = json.loads((ckpt_dir / META_FILE).read_text())
    except (OSError, ValueError) as e:
        raise CorruptArtifactError(f"{ckpt_dir / META_FILE}: unreadable ({e})") from e
    if meta.get("artifact") != ARTIFACT_KIND:
        raise MismatchError(f"{ckpt_dir}: not a policy checkpoint (artifact {meta.get('artifact')!r})")
    if int(meta.get("format_version", -1)) > FORMAT_VERSION:
        raise MismatchError(
            f"{ckpt_dir}: checkpoint format {meta.get('format_version')} is newer than this code reads "
            f"({FORMAT_VERSION})"
        )
    return meta


def check_meta(
    meta: dict,
    where: Path,
    *,
    task: str | None = None,
    num_arms: int | None = None,
    image_size: tuple[int, int] | None = None,
    kind: str | None = None,
) -> None:
    """One-line MismatchError for each way a checkpoint can be the wrong one."""
    checks = (
        ("task", task, meta.get("task")),
        ("arm count", num_arms, meta.get("num_arms")),
        ("image size", list(image_size) if image_size else None, meta.get("image_size")),
        ("policy kind", kind, meta.get("policy_kind")),
    )
    for name, want, got in checks:
        if want is not None and want != got:
            raise MismatchError(
                f"{where}: checkpoint was trained for {name} {got!r}, but {want!r} was asked for"
            )


def check_dispatch_frame(meta: dict, cfg: PolicyConfig, where: Path) -> None:
    """A GauDP is only meaningful with the grids it was trained on: refuse a checkpoint whose recorded
    dispatch frame is not its variant's. Format-1 checkpoints record none and always dispatched in view
    0's frame, which is the unify_coords variant's."""
    if not cfg.uses_gaussians:
        return
    recorded = meta.get("dispatch_frame", "cam0" if int(meta.get("format_version", 1)) < 2 else None)
    if recorded != cfg.variant.frame:
        raise MismatchError(
            f"{where}: its grids were dispatched in the {recorded!r} frame, but {cfg.variant.name} dispatches "
            f"in {cfg.variant.frame!r}; relabel it (meta.json 'ablation' and config) as a variant of that frame"
        )


def check_action_head(meta: dict, cfg: PolicyConfig, where: Path) -> None:
    """The head meta records (format 3 on; every earlier checkpoint is a diffusion policy) must be the one
    its config's variant builds, or the weights would be read into the wrong network."""
    recorded = meta.get("action_head", "diffusion")
    if recorded != cfg.head:
        raise MismatchError(
            f"{where}: meta records a {recorded!r} action head, but its config ({cfg.variant.name}) builds "
            f"a {cfg.head!r} one"
        )


def _load_tensors(path: Path) -> dict[str, torch.Tensor]:
    try:
        tensors = load_file(str(path))
    except Exception as e:  # safetensors raises several types for truncated / garbled files
        raise CorruptArtifactError(f"{path}: cannot read safetensors ({e})") from e
    return expand(tensors, path)  # an int8 export's rows times their scales


def load_policy(
    path: str | os.PathLike,
    *,
    reconstructor: torch.nn.Module | None = None,
    use_ema: bool = True,
    device: str | torch.device = "cpu",
    task: str | None = None,
    num_arms: int | None = None,
    image_size: tuple[int, int] | None = None,
    kind: str | None = None,
    load_recon: bool = True,
) -> tuple[PolicyBase, dict[str, Any]]:
    """Rebuild the policy a checkpoint (or run dir) describes, with EMA weights by default, in eval mode.

    GauDP: without `reconstructor`, the one recorded in meta["recon"]["path"] is loaded when it exists
    (load_recon); otherwise the policy runs only on batches that carry precomputed grids.
    """
    ckpt = resolve_checkpoint(path)
    if ckpt is None:
        raise CorruptArtifactError(
            f"{path}: no policy checkpoint found (expected {META_FILE} or {LATEST_FILE})"
        )
    meta = read_meta(ckpt)
    check_meta(meta, ckpt, task=task, num_arms=num_arms, image_size=image_size, kind=kind)
    cfg = from_dict(PolicyConfig, meta["config"])
    check_dispatch_frame(meta, cfg, ckpt)
    check_action_head(meta, cfg, ckpt)
    if reconstructor is None and load_recon and cfg.uses_gaussians and meta.get("recon"):
        recon_path = recorded_recon_path(meta, ckpt)
        if recon_path is not None and recon_path.exists():
            from gaudp.recon.checkpoint import load_checkpoint

            reconstructor = load_checkpoint(recon_path).model
    policy = build_policy(cfg, reconstructor)
    load_policy_state(policy, _load_tensors(ckpt / MODEL_FILE), ckpt)
    if use_ema and (ckpt / EMA_FILE).exists():
        load_ema_into(policy, _load_tensors(ckpt / EMA_FILE), ckpt)
    return policy.to(device).eval(), meta


def recorded_recon_path(meta: dict[str, Any], ckpt_dir: Path) -> Path | None:
    """The reconstructor a GauDP checkpoint names; a relative path (exported pairs) is read from ckpt_dir."""
    p = (meta.get("recon") or {}).get("path")
    if not p:
        return None
    p = Path(p)
    return p if p.is_absolute() else (ckpt_dir / p).resolve()


def load_policy_state(policy: PolicyBase, state: dict[str, torch.Tensor], where: Path) -> None:
    missing, unexpected = policy.load_state_dict(state, strict=False)
    missing = [k for k in missing if not k.startswith("reconstructor.")]
    if missing or unexpected:
        raise MismatchError(
            f"{where}: weights do not fit this policy ({len(missing)} missing, {len(unexpected)} unexpected, "
            f"e.g. {(missing or unexpected)[0]!r})"
        )


@torch.no_grad()
def load_ema_into(policy: PolicyBase, ema: dict[str, torch.Tensor], where: Path) -> None:
    params = dict(policy.named_parameters())
    for name, value in ema.items():
        if name not in params or params[name].shape != value.shape:
            raise MismatchError(f"{where}: EMA tensor {name!r} does not fit this policy")
        params[name].copy_(value)
