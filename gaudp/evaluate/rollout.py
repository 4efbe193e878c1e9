"""The closed loop: any ActionSource on a task env, up to the step limit, judged only by the task's evaluate().

One step: observe, act, env.step, then ask the task's own predicate. A recorded rollout renders every camera at
every step; an unrecorded one only the cameras its source reads, at the steps it reads them (a policy with
To 3 and Ta 6 reads half of them). `success_check="step"` stops at the first step it holds; `"chunk"` is
RoboFactory's protocol (eval_multi_dp.py checks `info["success"]` only after each executed chunk).
Every rollout yields an EpisodeRecord (gaudp.types): frames when `record_frames`, always qpos,
executed actions, predicted chunks per arm, TCP positions and timings, so a failure can be replayed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from gaudp.errors import BadInputError
from gaudp.evaluate.sources import ActionSource
from gaudp.types import EpisodeRecord, StepRecord

SUCCESS_CHECKS = ("step", "chunk")


@dataclass
class RolloutConfig:
    """max_steps None = the task's own limit (TaskSpec.max_episode_steps)."""

    max_steps: int | None = None
    record_frames: bool = True
    record_depth: bool = False
    stop_on_success: bool = True
    success_check: str = "step"

    def __post_init__(self) -> None:
        if self.max_steps is not None and self.max_steps < 1:
            raise BadInputError(
                f"expected a positive number of steps, got {self.max_steps}", field="max_steps"
            )
        if self.success_check not in SUCCESS_CHECKS:
            raise BadInputError(
                f"{self.success_check!r} is not one of {', '.join(SUCCESS_CHECKS)}", field="success_check"
            )


def base_pose(p, yaw_deg: float) -> np.ndarray:
    """world_from_base (4, 4) of an arm base at p with a yaw about +z (what the UI places arms by)."""
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = p
    return T


def _success(env) -> bool:
    info = env.unwrapped.evaluate()
    s = info["success"]
    return (
        bool(s.reshape(-1)[0].item()) if isinstance(s, torch.Tensor) else bool(np.asarray(s).reshape(-1)[0])
    )


def _tcp_positions(env) -> np.ndarray:
    u = env.unwrapped
    return np.stack([u.tcp_pose(i).p for i in range(len(u.agent.agents))]).astype(np.float32)


def rollout(
    env,
    source: ActionSource,
    seed: int,
    cfg: RolloutConfig | None = None,
    perturb: Callable[[object, int], dict] | None = None,
) -> EpisodeRecord:
    """Run one episode of `source` on `env` (a gaudp.sim env) from reset(seed). Returns its EpisodeRecord.

    perturb(env, seed) -> info is applied right after reset (gaudp.evaluate.robustness), before the
    first observation. record.meta holds steps, first_success_step, policy_calls, timings.
    """
    from gaudp.sim import get_cameras, get_observation, get_qpos

    cfg = cfg or RolloutConfig()
    u = env.unwrapped
    spec = u.SPEC
    max_steps = cfg.max_steps or spec.max_episode_steps
    t_start = time.perf_counter()
    env.reset(seed=int(seed))
    perturb_info = perturb(env, int(seed)) if perturb is not None else {}
    source.reset(int(seed))
    render = source.needs_observation or cfg.record_frames
    cams = get_cameras(env) if render else {}
    steps: list[StepRecord] = []
    success, first_success = False, None
    t_render = t_act = t_sim = 0.0
    latencies: list[float] = []
    # recording keeps every camera at every step; otherwise only what the source reads is rendered
    shown = None if cfg.record_frames else getattr(source, "cameras", None)
    for t in range(max_steps):
        t0 = time.perf_counter()
        obs = (
            get_observation(env, depth=cfg.record_depth or _needs_depth(source), cameras=shown)
            if render and (cfg.record_frames or _reads_this_step(source))
            else {"qpos": get_qpos(env)}
        )
        t1 = time.perf_counter()
        act = source.act(obs)
        t2 = time.perf_counter()
        tcp = _tcp_positions(env)
        action = np.asarray(act.action, np.float32).reshape(spec.num_arms, -1)
        env.step({name: action[i] for i, name in enumerate(spec.agent_names)})
        ok = _success(env)
        t3 = time.perf_counter()
        t_render, t_act, t_sim = t_render + t1 - t0, t_act + t2 - t1, t_sim + t3 - t2
        if act.latency_s is not None:
            latencies.append(act.latency_s)
        if ok and first_success is None:
            first_success = t
        info = {"tcp_pos": tcp, **act.info}
        frames = obs.get("cameras", {}) if cfg.record_frames else {}
        steps.append(
            StepRecord(
                step=t,
                rgb={k: v["rgb"] for k, v in frames.items()},
                depth={k: v["depth"] for k, v in frames.items() if cfg.record_depth and "depth" in v},
                qpos=np.asarray(obs["qpos"], np.float32),
                action=action,
                predicted_chunk=act.chunk,
                gaussians=act.gaussians if cfg.record_frames else None,
                gaussians_frame_world_from=act.gaussians_world_from if cfg.record_frames else None,
                dispatched=act.dispatched if cfg.record_frames else None,
                success=ok,
                policy_latency_s=act.latency_s,
                info=info,
            )
        )
        checked = cfg.success_check == "step" or act.chunk_end
        if ok and checked:
            success = True
            if cfg.stop_on_success:
                break
    if not success:
        steps[-1].info["failure"] = f"no success within {len(steps)} steps" + (
            f" (success seen at step {first_success} between chunk checks)"
            if first_success is not None
            else ""
        )
    meta = {
        "control_dt": 1.0 / spec.control_freq,
        "agent_base_poses": np.stack([base_pose(a.p, a.yaw_deg) for a in spec.arms]),
        "agent_cameras": [c for c in spec.camera_names if "global" not in c][: spec.num_arms],
        "steps": len(steps),
        "max_steps": max_steps,
        "first_success_step": first_success,
        "success_check": cfg.success_check,
        "policy_calls": len(latencies),
        "policy_latency_s": latencies,
        "timings": {
            "render_s": t_render,
            "act_s": t_act,
            "sim_s": t_sim,
            "total_s": time.perf_counter() - t_start,
        },
        "perturbations": perturb_info,
    }
    return EpisodeRecord(
        task=spec.id,
        seed=int(seed),
        cameras=dict(cams),
        agent_names=list(spec.agent_names),
        steps=steps,
        success=success,
        source=source.name,
        meta=meta,
    )


def _reads_this_step(source) -> bool:
    needed = getattr(source, "observation_needed", None)
    return needed() if needed is not None else True


def _needs_depth(source) -> bool:
    from gaudp.types import OBS_DEPTH

    return OBS_DEPTH in getattr(source, "keys", ())
