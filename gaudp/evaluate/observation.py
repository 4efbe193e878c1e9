"""The policy's observation from a live env, built exactly as training builds it from the store.

Training (gaudp/data/sampler.py `WindowDataset._load`) reads the stored uint8 RGB, resizes it with
cv2 INTER_AREA to the policy's image size, divides by 255, rescales the float32 K by the same factors,
and takes the store's `state` (per arm 7 measured joints + the gripper command in effect, which is the
last executed command, open = 1.0 before the first action: gaudp/experts/collect.py). Any difference
here is a train/test shift that no amount of training fixes, so this module is the one place it lives
and tests/evaluate compares it against WindowDataset on a stored frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from gaudp.errors import BadInputError
from gaudp.types import ARM_ACTION_DIM, OBS_DEPTH, OBS_K, OBS_RGB, OBS_STATE, OBS_WORLD_FROM_CAM

ARM_DOF = 7
GRIPPER_OPEN = 1.0  # the expert's initial gripper command (gaudp.experts.executor.GRIPPER_OPEN)


def policy_input_keys(cfg) -> tuple[str, ...]:
    """Extra observation keys a policy config needs besides rgb/state (its variant's, as training reads)."""
    return cfg.variant.extra_keys


def agent_cameras(task: str) -> list[str]:
    """The per-agent cameras in agent order: the policy's V views (the global camera is not an input)."""
    from gaudp.experts.collect import store_spec

    return list(store_spec(task, "fast").agent_cameras)


def policy_state(qpos: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """qpos (A, 9) measured + gripper (A,) last executed commands -> state (A*8,) float32, the store's layout."""
    qpos = np.asarray(qpos)
    gripper = np.asarray(gripper, dtype=np.float64).reshape(-1)
    if qpos.ndim != 2 or qpos.shape[1] < ARM_DOF or len(gripper) != qpos.shape[0]:
        raise BadInputError(
            f"policy_state: expected qpos (A, 9) and gripper (A,), got {qpos.shape} and {gripper.shape}"
        )
    parts = [np.concatenate([qpos[i, :ARM_DOF], [gripper[i]]]) for i in range(qpos.shape[0])]
    return np.asarray(np.concatenate(parts), dtype=np.float32)


def policy_observation(
    frame: dict,
    state: np.ndarray,
    cameras: Sequence[str],
    image_size: tuple[int, int] | None,
    extra_keys: Sequence[str] = (),
    device: str | torch.device = "cpu",
) -> dict[str, torch.Tensor]:
    """One observation step for `policy.select_action`, B = 1 and no To dim.

    frame: gaudp.sim.get_observation output; state (A*8,) from `policy_state`. Returns rgb (1, V, 3, h, w)
    float32 in [0, 1], state (1, A*8), and on request K (1, V, 3, 3) at (h, w), depth (1, V, h, w) metres,
    world_from_cam (1, V, 4, 4).
    """
    import cv2

    missing = [c for c in cameras if c not in frame.get("cameras", {})]
    if missing:
        raise BadInputError(
            f"policy_observation: frame lacks cameras {missing}; has {list(frame.get('cameras', {}))}"
        )
    rgbs, Ks, depths, poses = [], [], [], []
    for cam in cameras:
        c = frame["cameras"][cam]
        rgb = np.asarray(c["rgb"], dtype=np.uint8)
        K = np.asarray(c["K"]).astype(np.float32)  # the store keeps K as float32
        depth = np.asarray(c["depth"], dtype=np.float32) if OBS_DEPTH in extra_keys else None
        if image_size is not None and tuple(image_size) != rgb.shape[:2]:
            h, w = image_size
            sy, sx = h / rgb.shape[0], w / rgb.shape[1]
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
            if depth is not None:
                depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
            K = K.copy()
            K[0, :] *= sx
            K[1, :] *= sy
        rgbs.append(rgb)
        Ks.append(K)
        if depth is not None:
            depths.append(depth)
        if OBS_WORLD_FROM_CAM in extra_keys:
            poses.append(np.asarray(c["world_from_cam"]).astype(np.float32))
    rgb = np.ascontiguousarray(np.stack(rgbs, 0).transpose(0, 3, 1, 2))  # (V, 3, h, w) uint8
    state = np.asarray(state, dtype=np.float32).reshape(-1)
    if len(state) % ARM_ACTION_DIM:
        raise BadInputError(f"policy_observation state: expected A*{ARM_ACTION_DIM} values, got {len(state)}")
    out = {OBS_RGB: torch.from_numpy(rgb).float().div_(255.0), OBS_STATE: torch.from_numpy(state)}
    if OBS_K in extra_keys:
        out[OBS_K] = torch.from_numpy(np.stack(Ks, 0))
    if depths:
        out[OBS_DEPTH] = torch.from_numpy(np.stack(depths, 0))
    if poses:
        out[OBS_WORLD_FROM_CAM] = torch.from_numpy(np.stack(poses, 0))
    return {k: v.unsqueeze(0).to(device) for k, v in out.items()}
