"""Reconstructor checkpoints: a directory `NAME.ckpt/` with config.json + model.safetensors (+ state.pt).

config.json names the model kind and its ReconConfig, so a checkpoint of another model (or a file that
is not a checkpoint) is refused with one line instead of a wall of state-dict key errors. state.pt holds
what an exact resume needs: optimizer, scheduler, the sampling generator and the step.

A checkpoint directory is written under a temporary name and renamed into place, so readers never see
a half-written one; training runs keep step-named checkpoints plus a `latest` pointer (atomic write),
laid out by gaudp.training.checkpoints (RECON_STEPS).
"""

from __future__ import annotations

import json
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from gaudp.config import from_dict, to_dict
from gaudp.errors import BadInputError, CorruptArtifactError, MismatchError
from gaudp.export import expand
from gaudp.io import atomic_write_json, package_versions
from gaudp.recon.config import ReconConfig
from gaudp.recon.model import ReconModel
from gaudp.training.checkpoints import RECON_STEPS, StepCheckpoints, read_marker

FORMAT_VERSION = 1
LATEST = RECON_STEPS.marker


@dataclass
class LoadedCheckpoint:
    model: ReconModel
    meta: dict[str, Any]  # config.json contents
    state: dict[str, Any] | None  # state.pt contents when asked for and present


def save_checkpoint(
    path: str | Path,
    model: ReconModel,
    meta: dict[str, Any] | None = None,
    state: dict[str, Any] | None = None,
    tensors: dict[str, torch.Tensor] | None = None,
) -> Path:
    """Write `path` (a directory) atomically; an existing checkpoint there is replaced. `tensors` replaces
    the model's own state dict (gaudp.export writes compacted weights this way)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex[:8]}.tmp"
    tmp.mkdir()
    try:
        info = {
            "kind": ReconModel.kind,
            "format_version": FORMAT_VERSION,
            "model": to_dict(model.cfg),
            "num_parameters": model.num_parameters(),
            "versions": package_versions(),
            **(meta or {}),
        }
        atomic_write_json(tmp / "config.json", info)
        if tensors is None:
            tensors = model.state_dict()
        tensors = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
        save_file(tensors, str(tmp / "model.safetensors"), metadata={"kind": ReconModel.kind})
        if state is not None:
            torch.save(state, tmp / "state.pt")
        old = None
        if path.exists():
            old = path.parent / f".{path.name}.{uuid.uuid4().hex[:8]}.old"
            path.rename(old)
        tmp.rename(path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def resolve(path: str | Path) -> Path:
    """A checkpoint dir, or a run dir holding a `latest` pointer -> the checkpoint dir."""
    path = Path(path)
    name = read_marker(path / LATEST)
    return path if name is None else path / name


def read_meta(path: str | Path) -> dict[str, Any]:
    path = resolve(path)
    cfg_path = path / "config.json"
    if not path.exists():
        raise BadInputError(f"checkpoint {path}: does not exist")
    if not cfg_path.is_file():
        raise MismatchError(f"checkpoint {path}: not a reconstructor checkpoint (no config.json)")
    try:
        meta = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as e:
        raise CorruptArtifactError(f"{cfg_path}: unreadable JSON ({e})") from None
    if meta.get("kind") != ReconModel.kind:
        raise MismatchError(
            f"checkpoint {path}: holds a {meta.get('kind')!r} model, expected {ReconModel.kind!r}"
        )
    if meta.get("format_version", 0) > FORMAT_VERSION:
        raise MismatchError(f"checkpoint {path}: format {meta['format_version']} is newer than this code's")
    return meta


def load_checkpoint(
    path: str | Path, device: str | torch.device = "cpu", with_state: bool = False
) -> LoadedCheckpoint:
    """Rebuild the model from config.json and load its weights (strictly)."""
    path = resolve(path)
    meta = read_meta(path)
    cfg = from_dict(ReconConfig, {"scale_cap": "clamp", **meta["model"]})  # older checkpoints: hard clamp
    model = ReconModel(cfg)
    wpath = path / "model.safetensors"
    if not wpath.is_file():
        raise CorruptArtifactError(f"checkpoint {path}: model.safetensors missing")
    try:
        tensors = load_file(str(wpath))
    except Exception as e:  # noqa: BLE001 - safetensors raises several types for damaged files
        raise CorruptArtifactError(f"{wpath}: unreadable ({e})") from None
    tensors = expand(tensors, wpath)  # an int8 export's rows times their scales
    want = model.state_dict()
    missing, extra = sorted(set(want) - set(tensors)), sorted(set(tensors) - set(want))
    bad = [k for k in want if k in tensors and tensors[k].shape != want[k].shape]
    if missing or extra or bad:
        first = (missing or extra or bad)[0]
        raise MismatchError(
            f"checkpoint {path}: weights do not match its config "
            f"({len(missing)} missing, {len(extra)} unexpected, {len(bad)} mis-shaped; e.g. {first})"
        )
    model.load_state_dict(tensors)
    model.to(device)
    state = None
    if with_state and (path / "state.pt").is_file():
        state = torch.load(path / "state.pt", map_location="cpu", weights_only=False)
    return LoadedCheckpoint(model=model, meta=meta, state=state)


def save_step(
    run_dir: str | Path, model: ReconModel, meta: dict[str, Any], state: dict[str, Any], keep: int
) -> Path:
    """A resumable step checkpoint `step_NNNNNNN.ckpt` (state["step"]), pointed at by `latest`; older ones pruned."""
    steps = StepCheckpoints(run_dir, RECON_STEPS)
    return steps.save(int(state["step"]), lambda p: save_checkpoint(p, model, meta, state), keep)
