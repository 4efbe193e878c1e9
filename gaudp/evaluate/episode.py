"""One recorded episode, of a policy checkpoint or of the task's expert, with every camera's frames.

What `gaudp-workbench record --rollout`, scripts/make_sample_record.py and `serve --ckpt` start from; the
same source and closed loop as `gaudp eval` (build_source + rollout), so a recorded episode is an evaluated
one.
"""

from __future__ import annotations

from pathlib import Path

from gaudp.evaluate.policy_source import build_source
from gaudp.evaluate.rollout import RolloutConfig, rollout
from gaudp.types import EpisodeRecord


def record_episode(
    task: str,
    seed: int,
    *,
    ckpt: str | Path | None = None,
    recon: str | Path | None = None,
    device: str = "auto",
    max_steps: int | None = None,
    profile: str = "fast",
    depth: bool = True,
    inference_steps: int | None = None,
) -> EpisodeRecord:
    """Roll out `ckpt` (a policy run or checkpoint dir; None = the expert) on `task` from reset(seed).

    recon overrides a GauDP policy's reconstructor; max_steps None = the task's limit. Depth is recorded
    when `depth` (the recon panel's depth error needs it at its reference step). inference_steps overrides
    the policy's denoising steps, as `eval --inference-steps` does.
    """
    from gaudp.sim import check_task, make_env

    check_task(task)
    spec = (
        {"source": "expert", "task": task}
        if ckpt is None
        else {
            "source": "policy",
            "task": task,
            "ckpt": str(ckpt),
            "recon": None if recon is None else str(recon),
            "device": device,
            "record_gaussians": False,
            "inference_steps": inference_steps,
        }
    )
    source = build_source(spec)
    env = make_env(task, profile=profile, render=True)
    try:
        return rollout(
            env, source, int(seed), RolloutConfig(max_steps=max_steps, record_frames=True, record_depth=depth)
        )
    finally:
        env.close()


_SERVE_CACHE: dict[tuple, tuple] = {}


def rollout_record(
    ckpt: str,
    task: str,
    seed: int,
    device: str = "auto",
    recon: str | None = None,
    profile: str | None = None,
    max_steps: int | None = None,
) -> EpisodeRecord:
    """One recorded closed-loop episode of a checkpoint (what `gaudp-workbench serve --ckpt` shows).

    The policy and the rendering env are kept for the next call with the same arguments (the viewer asks
    for one seed after another; loading and the first render cost seconds each)."""
    from gaudp.sim import make_env

    key = (str(ckpt), task, device, str(recon), profile)
    if key not in _SERVE_CACHE:
        for old_env, _ in _SERVE_CACHE.values():
            old_env.close()
        _SERVE_CACHE.clear()
        source = build_source(
            {
                "source": "policy",
                "task": task,
                "ckpt": ckpt,
                "recon": recon,
                "device": device,
                "record_gaussians": True,
            }
        )
        _SERVE_CACHE[key] = (make_env(task, profile=profile or "fast", render=True), source)
    env, source = _SERVE_CACHE[key]
    return rollout(env, source, int(seed), RolloutConfig(max_steps=max_steps, record_frames=True))
