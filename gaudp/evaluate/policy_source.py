"""Which policy an evaluation runs: its checkpoint checked against the task, loaded with the reconstructor it
needs, and wrapped as an ActionSource.

`build_source` takes a picklable description, so a worker process builds its own source from what the parent
sends; every path that rolls out a policy (eval, replay, record, serve) goes through it, so what the
workbench shows is what was evaluated.
"""

from __future__ import annotations

import os
from pathlib import Path

from gaudp.errors import BadInputError


def checked_checkpoint(ckpt: str | os.PathLike, task: str) -> tuple[Path, dict]:
    """(checkpoint dir, meta) of a policy checkpoint for `task`; no checkpoint there, or one of another task
    or arm count, is a one-line error naming the flag."""
    from gaudp.policy.checkpoint import check_meta, read_meta, resolve_checkpoint
    from gaudp.sim import check_task

    spec = check_task(task)
    ckpt_dir = resolve_checkpoint(ckpt)
    if ckpt_dir is None:
        raise BadInputError(
            f"{ckpt}: no policy checkpoint there (expected meta.json or checkpoints/latest.json)",
            field="ckpt",
        )
    meta = read_meta(ckpt_dir)
    check_meta(meta, ckpt_dir, task=task, num_arms=spec.num_arms)
    return ckpt_dir, meta


def uses_reconstructor(meta: dict) -> bool:
    """Whether a policy checkpoint's meta describes a variant that calls the reconstructor (the expert and
    do-nothing sources have no policy, so no meta)."""
    from gaudp.variants import get_variant

    if not meta.get("policy_kind"):
        return False
    return get_variant(str(meta.get("policy_kind")), str(meta.get("ablation", "none"))).uses_gaussians


def load_eval_policy(
    ckpt: str | os.PathLike,
    task: str,
    device: str = "auto",
    recon: str | os.PathLike | None = None,
    recon_dtype: str = "auto",
):
    """(policy, meta, ckpt_dir) for `task`: a checkpoint of another task or arm count is a one-line MismatchError.

    GauDP's frozen reconstructor comes from `recon`, else from the path recorded in the checkpoint meta; its
    transformer blocks run in `recon_dtype` (gaudp.recon.model.resolve_trunk_dtype).
    """
    from gaudp.policy.checkpoint import load_policy, recorded_recon_path
    from gaudp.sim import check_task

    ckpt_dir, meta = checked_checkpoint(ckpt, task)
    spec = check_task(task)
    reconstructor = None
    if uses_reconstructor(meta):
        path = recon or recorded_recon_path(meta, ckpt_dir)
        if not path:
            raise BadInputError(
                f"{ckpt_dir} is a GauDP policy and records no reconstructor path; pass --recon", field="recon"
            )
        if not Path(path).exists():
            raise BadInputError(
                f"reconstructor checkpoint {path} (from the policy meta) does not exist", field="recon"
            )
        from gaudp.recon.checkpoint import load_checkpoint

        reconstructor = load_checkpoint(path).model
    from gaudp.training.device import resolve_device

    dev = resolve_device(device)
    policy, meta = load_policy(
        ckpt_dir, reconstructor=reconstructor, device=dev, task=task, num_arms=spec.num_arms
    )
    if getattr(policy, "reconstructor", None) is not None:
        from gaudp.recon.model import resolve_trunk_dtype

        policy.reconstructor.set_trunk_dtype(resolve_trunk_dtype(recon_dtype, dev))
    return policy, meta, ckpt_dir


def build_source(spec: dict):
    """An ActionSource from a picklable description (what worker processes receive)."""
    from gaudp.evaluate.observation import agent_cameras
    from gaudp.evaluate.sources import ExpertReplaySource, HoldSource, PolicySource

    kind = spec["source"]
    if kind == "hold":
        return HoldSource()
    if kind == "expert":
        return ExpertReplaySource(spec["task"])
    policy, meta, _ = load_eval_policy(
        spec["ckpt"], spec["task"], spec["device"], spec.get("recon"), spec.get("recon_dtype", "auto")
    )
    name = f"policy:{meta.get('policy_kind')}" + (
        "" if meta.get("ablation", "none") == "none" else f"-{meta['ablation']}"
    )
    return PolicySource(
        policy,
        agent_cameras(spec["task"]),
        device=next(policy.parameters()).device,
        name=name,
        record_gaussians=spec.get("record_gaussians", False),
        num_inference_steps=spec.get("inference_steps"),
    )


def policy_parameters(meta: dict) -> int:
    """The policy's parameter count from its checkpoint's config (built on the meta device: no weights)."""
    import torch

    from gaudp.config import from_dict
    from gaudp.policy import PolicyConfig, build_policy, count_parameters

    with torch.device("meta"):
        return count_parameters(build_policy(from_dict(PolicyConfig, meta["config"])))
