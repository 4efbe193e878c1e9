"""Compact, shippable copies of trained checkpoints: EMA weights only, large tensors as float16 (or int8).

A training step directory holds weights, EMA weights and optimiser state (134 MB for the cpu DP); what a
user needs to evaluate or serve is the EMA weights and meta (17 MB as float16). Small tensors (biases,
norms, the action normaliser) stay float32: they are a rounding error in size and not in accuracy.
Loading casts back to float32, so an exported checkpoint is used exactly like any other.

"int8" halves float16 again for the weight matrices and kernels (ndim >= 2): each output row is stored as
int8 with one float32 scale (symmetric, max |w| / 127), the layout of weight-only int8 quantisation. It is
for reconstructors shipped beside a policy, where the repository's size is the constraint;
benchmarks/export_int8.py measures what it changes in the dispatched grids and the policy's actions, and
`gaudp-workbench compare` in the rendered views.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from gaudp.errors import BadInputError, CorruptArtifactError, MismatchError

DTYPES = {"float16": torch.float16, "float32": torch.float32, "int8": torch.int8}
SMALL_TENSOR = 4096  # elements; tensors up to this size keep float32
INT8_SCALE = ".int8_scale"  # key suffix of an int8 tensor's per-row scales


def quantize_int8(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """w [out, ...] float -> (q [out, ...] int8, scale [out, 1, ...] float32) with w ~= q * scale."""
    w = w.float()
    rows = w.reshape(w.shape[0], -1)
    scale = (rows.abs().amax(dim=1) / 127.0).clamp_min(torch.finfo(torch.float32).tiny)
    scale = scale.reshape(-1, *([1] * (w.ndim - 1)))
    return torch.round(w / scale).clamp(-127, 127).to(torch.int8), scale


def stored_dtype(meta: dict) -> str:
    """How a checkpoint's large tensors are stored: the dtype its export recorded, else float32 (a training's
    own weights)."""
    return (meta.get("exported") or {}).get("dtype", "float32")


def compact(state: dict[str, torch.Tensor], dtype: str) -> dict[str, torch.Tensor]:
    """The tensors to store: large float tensors as `dtype`; with int8, matrices and kernels as int8 rows plus
    their scales (key + INT8_SCALE) and large vectors as float16."""
    if dtype not in DTYPES:
        raise BadInputError(f"expected one of {', '.join(DTYPES)}, got {dtype!r}", field="dtype")
    out: dict[str, torch.Tensor] = {}
    for k, v in state.items():
        if not (v.is_floating_point() and v.numel() > SMALL_TENSOR):
            out[k] = v.contiguous()
        elif dtype == "int8" and v.ndim >= 2 and v.shape[0] > 1:  # rows to scale one by one
            out[k], out[k + INT8_SCALE] = (t.contiguous() for t in quantize_int8(v))
        else:
            out[k] = v.to(torch.float16 if dtype == "int8" else DTYPES[dtype]).contiguous()
    return out


def expand(tensors: dict[str, torch.Tensor], where: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Stored tensors (read from the file `where`) -> a state dict: int8 rows times their scales, as float32
    (others as stored; loading into a module casts them). An int8 tensor without its scale, or a scale of the
    wrong shape, is a damaged file: raw integers must never load as weights."""
    if not any(v.dtype == torch.int8 or k.endswith(INT8_SCALE) for k, v in tensors.items()):
        return tensors
    out = {}
    for k, v in tensors.items():
        if k.endswith(INT8_SCALE):
            if k[: -len(INT8_SCALE)] not in tensors:
                raise CorruptArtifactError(f"{where}: int8 scales {k!r} belong to no tensor")
            continue
        if v.dtype != torch.int8:
            out[k] = v
            continue
        scale = tensors.get(k + INT8_SCALE)
        if scale is None or scale.shape != (v.shape[0], *([1] * (v.ndim - 1))):
            got = "none" if scale is None else tuple(scale.shape)
            raise CorruptArtifactError(
                f"{where}: int8 tensor {k!r} {tuple(v.shape)}: its row scales are {got}"
            )
        out[k] = v.float() * scale.float()
    return out


def artifact_kind(path: str | os.PathLike) -> str:
    """'policy' or 'recon' for a checkpoint or run directory; a clear error for anything else."""
    from gaudp.policy.checkpoint import resolve_checkpoint
    from gaudp.recon import checkpoint as recon_ckpt

    p = Path(path)
    if not p.exists():
        raise BadInputError(f"{path}: no such checkpoint or run directory")
    try:
        if resolve_checkpoint(p) is not None:
            return "policy"
    except MismatchError:
        pass
    try:
        recon_ckpt.read_meta(recon_ckpt.resolve(p))
        return "recon"
    except (MismatchError, BadInputError, OSError):
        pass
    raise BadInputError(f"{path}: neither a policy nor a reconstructor checkpoint (or run directory)")


def export_recon(src: str | os.PathLike, out: str | os.PathLike, dtype: str = "float16") -> Path:
    from gaudp.recon import checkpoint as recon_ckpt

    loaded = recon_ckpt.load_checkpoint(src)
    meta = {
        k: v
        for k, v in loaded.meta.items()
        if k not in ("kind", "format_version", "model", "num_parameters", "versions")
    }
    meta["exported"] = {"from": str(recon_ckpt.resolve(src).resolve()), "dtype": dtype}
    if "trained_seeds" not in meta:  # read index records now, while the training store is still on disk
        from gaudp.recon.heldout import lineage

        meta.update(lineage(meta, str(src)).to_meta())
    return recon_ckpt.save_checkpoint(
        out, loaded.model, meta, tensors=compact(loaded.model.state_dict(), dtype)
    )


def export_policy(
    src: str | os.PathLike,
    out: str | os.PathLike,
    dtype: str = "float16",
    recon: str | os.PathLike | None = None,
) -> Path:
    """EMA weights of the checkpoint `src` resolves to -> `out`. GauDP: `recon` (an exported reconstructor)
    is recorded relative to `out`, so the pair can move together (e.g. into the repository)."""
    from gaudp.policy.checkpoint import load_policy, policy_state, resolve_checkpoint, save_checkpoint

    policy, meta = load_policy(src, use_ema=True, load_recon=False)
    meta: dict[str, Any] = dict(meta)
    meta["exported"] = {"from": str(resolve_checkpoint(src).resolve()), "weights": "ema", "dtype": dtype}
    if policy.cfg.uses_gaussians:
        if recon is None:
            raise BadInputError(
                "a GauDP checkpoint needs its (exported) reconstructor to travel with it", field="recon"
            )
        if artifact_kind(recon) != "recon":
            raise BadInputError(f"{recon}: not a reconstructor checkpoint", field="recon")
        rel = os.path.relpath(Path(recon).resolve(), Path(out).resolve())
        recorded = meta.get("recon") or {}
        meta["recon"] = {
            **recorded,
            "path": rel,
            # a training's recon path, or an export's own record of it when an export is exported again
            "trained_with": recorded.get("trained_with") or recorded.get("path"),
        }
    return save_checkpoint(out, policy, meta, tensors=compact(policy_state(policy), dtype))
