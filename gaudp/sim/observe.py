"""Observations for the rest of the project: per camera RGB, depth (metres), K and world_from_cam (OpenCV).

Rendering happens here, on demand, and only here: envs are built with obs_mode "none" so env.step() never
renders, and a caller pays one render for each step it asks pictures of, for the cameras it names. Cameras are static,
so their K and pose are read once per scene build and cached on the env.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch

from gaudp.errors import BadInputError
from gaudp.types import Camera

DEPTH_QUANTUM_M = 1e-3  # the renderer's depth is integer millimetres; so are the store's and the PNGs'

# OpenGL camera (x right, y up, z back) -> OpenCV camera (x right, y down, z forward).
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _camera_cache(env) -> dict[str, Camera]:
    u = env.unwrapped
    sensors = getattr(u.scene, "sensors", None) or {}
    key = tuple(id(s) for s in sensors.values())
    cache = getattr(u, "_gaudp_camera_cache", None)
    if cache is not None and cache[0] == key:
        return cache[1]
    cams = {}
    for name, s in sensors.items():
        params = s.get_params()
        K = _np(params["intrinsic_cv"])[0].astype(np.float64)
        world_from_cam = _np(params["cam2world_gl"])[0].astype(np.float64) @ _GL_TO_CV
        cams[name] = Camera(
            K=K, world_from_cam=world_from_cam, width=s.config.width, height=s.config.height, name=name
        )
    u._gaudp_camera_cache = (key, cams)
    return cams


def get_cameras(env) -> dict[str, Camera]:
    """Every task camera as a gaudp Camera (K (3, 3), world_from_cam (4, 4), OpenCV). Needs a renderer."""
    cams = _camera_cache(env)
    if not cams:
        raise BadInputError("get_cameras: this env has no cameras; build it with make_env(..., render=True)")
    return cams


def get_qpos(env, env_idx: int = 0) -> np.ndarray:
    """Every arm's qpos, (A, 9) float32, arms in panda-0..panda-{A-1} order."""
    agents = env.unwrapped.agent.agents
    return np.stack([_np(a.robot.get_qpos())[env_idx] for a in agents]).astype(np.float32)


def get_observation(env, env_idx: int = 0, depth: bool = True, cameras: Iterable[str] | None = None) -> dict:
    """Render the cameras once and return {"cameras": {name: {rgb, depth, K, world_from_cam}}, "qpos": (A, 9)}.

    cameras: the names to render (default: every task camera); a policy reads only its agents' cameras,
    and each one left out saves a capture (~7 ms at the fast profile on this CPU).
    rgb (H, W, 3) uint8; depth (H, W) float32 metres along the camera z axis (0 where nothing was hit; both
    shader packs hand depth over as int16 millimetres, so it is quantised to 1 mm);
    K (3, 3) float64; world_from_cam (4, 4) float64, OpenCV convention.
    """
    u = env.unwrapped
    cams = get_cameras(env)
    sensors = u.scene.sensors
    names = list(sensors) if cameras is None else list(cameras)
    unknown = [n for n in names if n not in sensors]
    if unknown:
        raise BadInputError(
            f"get_observation: no camera {', '.join(unknown)}; this task has {', '.join(sensors)}",
            field="cameras",
        )
    u.scene.update_render(update_sensors=True, update_human_render_cameras=False)
    for name in names:
        sensors[name].capture()
    out = {}
    for name in names:
        pics = sensors[name].get_obs(rgb=True, depth=depth, position=False, segmentation=False)
        entry = {
            "rgb": np.ascontiguousarray(_np(pics["rgb"])[env_idx, ..., :3]).astype(np.uint8, copy=False),
            "K": cams[name].K,
            "world_from_cam": cams[name].world_from_cam,
        }
        if depth:
            d = _np(pics["depth"])[env_idx, ..., 0]
            entry["depth"] = (
                (d.astype(np.float32) * DEPTH_QUANTUM_M) if d.dtype.kind in "iu" else d.astype(np.float32)
            )
        out[name] = entry
    return {"cameras": out, "qpos": get_qpos(env, env_idx)}
