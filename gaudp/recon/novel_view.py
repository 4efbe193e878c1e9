"""A camera no training episode rendered, replayed from stored episodes: compare's truly novel view.

The global camera cannot serve as one: it sits at one fixed pose in every episode of a task and is a
render target in every finetuning batch, so there only the episodes are held out, not the view. The novel
camera is the global camera orbited by NOVEL_YAW_DEG (30 degrees) about the world's vertical axis through
the table centre (x = y = 0, the middle of the workspace the arms surround), keeping its height, its
distance from that axis and its pitch: one fixed, documented offset, the same for every task, episode and
model, at a pose no task camera (so no finetuning render) uses.

Its pictures come from the simulator. The store keeps each episode's seed, actions and joint positions
but not its simulator states; the experts are deterministic, so the states are rebuilt the way
collection's first pass makes them: reset(seed) in an env without a renderer, then the recorded actions,
saving env.get_state_dict() before the action of every wanted step. Each state is then set into a
rendering env whose global camera sits at the novel pose (set_state_dict, as collection's second pass
does) and rendered. The replay is checked against the store (the arms' joints against the recorded qpos,
the agent cameras' pictures against the recorded ones, the novel camera's pose against the orbit of the
stored global pose); a store the replay does not reproduce is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gaudp.errors import MismatchError

GLOBAL_CAMERA = "head_camera_global"
NOVEL_YAW_DEG = 30.0
POSE_RULE = (
    f"{GLOBAL_CAMERA} orbited by {NOVEL_YAW_DEG:g} deg about the world z axis through x = y = 0 "
    "(height, pitch and distance from the axis kept)"
)
# replay tolerances: the simulator is deterministic, so a replay of the same store matches to rounding
MAX_QPOS_ERR_RAD = 1e-3
MAX_AGENT_RGB_DIFF = 4.0  # mean absolute difference, 0-255 levels
MAX_POSE_ERR = 1e-3  # metres / rotation-matrix entries


def orbit_about_vertical(world_from_cam: np.ndarray, yaw_deg: float = NOVEL_YAW_DEG) -> np.ndarray:
    """(4, 4) world_from_cam -> the same camera carried round the world z axis (through x = y = 0)."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    rot = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float64)
    return rot @ np.asarray(world_from_cam, np.float64)


def unavailable_reason(store) -> str | None:
    """Why the novel view cannot be rendered for `store` (None: it can)."""
    from gaudp.sim import TASKS

    if store.spec.task not in TASKS:
        return f"store task {store.spec.task!r} is not a simulator task, so there is no scene to replay"
    if GLOBAL_CAMERA not in store.spec.cameras:
        return f"the store has no {GLOBAL_CAMERA} to orbit"
    return None


@dataclass
class NovelFrames:
    """frames: (episode index, step) -> {rgb (H, W, 3) uint8, depth (H, W) metres, K (3, 3),
    world_from_cam (4, 4) OpenCV} at the store's resolution; info: what compare.json records."""

    frames: dict[tuple[int, int], dict[str, np.ndarray]] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


def _snapshot(d):
    """A deep copy of env.get_state_dict() (its tensors may be views of live simulator buffers)."""
    if isinstance(d, dict):
        return {k: _snapshot(v) for k, v in d.items()}
    return d.clone() if hasattr(d, "clone") else np.array(d, copy=True)


def _novel_pose(task: str, yaw_deg: float):
    import sapien

    from gaudp.sim import TASKS
    from gaudp.sim.base import camera_pose, sp, yaw_quat

    spec = next(c for c in TASKS[task].cameras if c.uid == GLOBAL_CAMERA)
    pose = camera_pose(spec)
    if not isinstance(pose, sapien.Pose):  # an eye / target camera is a batched ManiSkill Pose (look_at)
        pose = sp(pose)
    return sapien.Pose(q=yaw_quat(math.radians(yaw_deg))) * pose


def render_novel_views(store, wanted: dict[int, list[int]], yaw_deg: float = NOVEL_YAW_DEG) -> NovelFrames:
    """Replay episodes `wanted` (episode index -> steps) and render the novel camera at those steps."""
    from gaudp.sim import get_cameras, get_observation, get_qpos, make_env

    reason = unavailable_reason(store)
    if reason is not None:
        raise MismatchError(f"no novel view: {reason}", field="data")
    spec = store.spec
    task, (h, w) = spec.task, spec.cameras[GLOBAL_CAMERA]
    out = NovelFrames()
    qpos_err, rgb_diff, pose_err = 0.0, 0.0, 0.0
    expected = None
    sim = rend = None
    try:
        sim = make_env(task, spec.profile, render=False)
        rend = make_env(
            task,
            spec.profile,
            render=True,
            width=w,
            height=h,
            sensor_configs={GLOBAL_CAMERA: {"pose": _novel_pose(task, yaw_deg)}},
        )
        uids = list(sim.unwrapped.agent.agents_dict)
        for e, steps in sorted(wanted.items()):
            steps = sorted(set(int(t) for t in steps))
            seed = int(store.episodes[e]["seed"])
            actions, qpos = store.read_array(e, "action"), store.read_array(e, "qpos")  # (T, A*8), (T, A, 9)
            sim.reset(seed=seed)
            states = {}
            for t in range(steps[-1] + 1):
                if t in steps:
                    qpos_err = max(qpos_err, float(np.abs(get_qpos(sim) - qpos[t]).max()))
                    states[t] = _snapshot(sim.unwrapped.get_state_dict())
                if t < steps[-1]:
                    a = actions[t].reshape(len(uids), -1)  # (A, 8): 7 joint targets + gripper per arm
                    sim.step({u: a[i] for i, u in enumerate(uids)})
            if qpos_err > MAX_QPOS_ERR_RAD:
                raise MismatchError(
                    f"replaying episode seed {seed} does not reproduce the store (arm joints off by "
                    f"{qpos_err:.2g} rad); it was recorded by another simulator",
                    field="data",
                )
            rend.reset(seed=seed)
            if expected is None:
                expected = orbit_about_vertical(
                    store.read_array(e, f"world_from_cam/{GLOBAL_CAMERA}", slice(0, 1))[0], yaw_deg
                )
                got = get_cameras(rend)[GLOBAL_CAMERA].world_from_cam
                pose_err = float(np.abs(got - expected).max())
                if pose_err > MAX_POSE_ERR:
                    raise MismatchError(
                        f"the store's {GLOBAL_CAMERA} is not the task's (the orbited pose is off by "
                        f"{pose_err:.2g}); it was recorded with other cameras",
                        field="data",
                    )
            for t in steps:
                rend.unwrapped.set_state_dict(states[t])
                obs = get_observation(rend)["cameras"]
                for cam in spec.agent_cameras:
                    stored = store.read_array(e, f"rgb/{cam}", slice(t, t + 1))[0].astype(np.float32)
                    rgb_diff = max(
                        rgb_diff, float(np.abs(obs[cam]["rgb"].astype(np.float32) - stored).mean())
                    )
                novel = obs[GLOBAL_CAMERA]
                out.frames[(e, t)] = {
                    "rgb": novel["rgb"],
                    "depth": novel["depth"].astype(np.float32),
                    "K": novel["K"].astype(np.float32),
                    "world_from_cam": novel["world_from_cam"].astype(np.float32),
                }
            if rgb_diff > MAX_AGENT_RGB_DIFF:
                raise MismatchError(
                    f"replaying episode seed {seed} renders other agent-camera pictures than the "
                    f"store's (mean difference {rgb_diff:.1f} of 255); it was recorded by another "
                    "simulator or render profile",
                    field="data",
                )
    finally:
        for env in (sim, rend):
            if env is not None:
                env.close()
    centres = [store.read_array(0, f"world_from_cam/{c}", slice(0, 1))[0][:3, 3] for c in spec.cameras]
    out.info = {
        "camera": f"novel ({POSE_RULE})",
        "rule": POSE_RULE,
        "yaw_deg": yaw_deg,
        "pivot": [0.0, 0.0],
        "world_from_cam": np.asarray(expected).round(6).tolist(),
        "min_distance_to_store_cameras_m": round(
            float(min(np.linalg.norm(expected[:3, 3] - c) for c in centres)), 4
        ),
        "replay": {
            "episodes": len(wanted),
            "frames": len(out.frames),
            "max_qpos_err_rad": qpos_err,
            "max_agent_rgb_mean_abs_diff": rgb_diff,
            "pose_err": pose_err,
        },
    }
    return out
