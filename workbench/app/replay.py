"""Dataset replay: an expert episode from the store -> EpisodeRecord, optionally with depth Gaussians.

The store holds what the sim rendered (RGB, depth, K, poses, qpos, actions) but no reconstruction; for
viewing, `gaussians_every` back-projects the agent cameras' depth into a pixel-aligned field in view 0's
camera frame (the reconstructor's frame), the same layout the learned model emits.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gaudp.errors import BadInputError
from gaudp.types import Camera, EpisodeRecord, StepRecord
from workbench.app.depth_gaussians import gaussians_from_depth, stack_views


def episode_to_record(
    episode: Any,
    *,
    task: str,
    agent_cameras: list[str],
    base_poses: np.ndarray | None = None,
    gaussians_every: int = 0,
    gaussian_stride: int = 2,
    control_dt: float = 0.05,
) -> EpisodeRecord:
    """`episode` is a gaudp.data.Episode (rgb/depth/K/world_from_cam per camera, qpos (T, A, 9), action (T, A*8)).

    Cameras are static per episode, so the first step's K and pose describe them.
    """
    T = int(episode.action.shape[0])
    A = int(episode.qpos.shape[1])
    if len(agent_cameras) != A:
        raise BadInputError(f"agent_cameras: expected {A} names (one per arm), got {agent_cameras}")
    if gaussians_every < 0:
        raise BadInputError(f"gaussians_every: expected >= 0, got {gaussians_every}")
    cams = {}
    for name, rgb in episode.rgb.items():
        cams[name] = Camera(
            K=np.asarray(episode.K[name][0], np.float64),
            world_from_cam=np.asarray(episode.world_from_cam[name][0], np.float64),
            width=int(rgb.shape[2]),
            height=int(rgb.shape[1]),
            name=name,
        )
    actions = np.asarray(episode.action).reshape(T, A, -1)
    success_steps = episode.meta.get("success_steps") if episode.meta else None
    first_success = int(episode.meta.get("first_success_step", T - 1)) if episode.meta else T - 1
    cam0 = cams[agent_cameras[0]]
    steps = []
    for t in range(T):
        g = None
        if gaussians_every and t % gaussians_every == 0:
            g = stack_views(
                [
                    gaussians_from_depth(
                        episode.rgb[c][t],
                        episode.depth[c][t],
                        cams[c],
                        stride=gaussian_stride,
                        frame="cam0",
                        world_from_frame=cam0.world_from_cam,
                    )
                    for c in agent_cameras
                ]
            )
        ok = (
            bool(success_steps[t])
            if success_steps is not None
            else bool(episode.success and t >= first_success)
        )
        steps.append(
            StepRecord(
                step=t,
                rgb={c: episode.rgb[c][t] for c in cams},
                depth={c: episode.depth[c][t] for c in cams},
                qpos=np.asarray(episode.qpos[t]),
                action=actions[t],
                gaussians=g,
                gaussians_frame_world_from=np.asarray(cam0.world_from_cam) if g is not None else None,
                success=ok,
                info={"gaussians_model": "depth"} if g is not None else {},
            )
        )
    meta: dict[str, Any] = {"control_dt": control_dt, "agent_cameras": list(agent_cameras)}
    if base_poses is not None:
        meta["agent_base_poses"] = np.asarray(base_poses, np.float64)
    return EpisodeRecord(
        task=task,
        seed=int(episode.seed),
        cameras=cams,
        agent_names=[f"panda-{i}" for i in range(A)],
        steps=steps,
        success=bool(episode.success),
        source="dataset",
        meta=meta,
    )
