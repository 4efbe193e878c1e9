"""Pose helpers shared by the solutions."""

from __future__ import annotations

import numpy as np
import sapien


def shifted(pose: sapien.Pose, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> sapien.Pose:
    """`pose` moved by a world-frame offset, orientation kept (RoboFactory's `pose + [0, 0, dz]`)."""
    return sapien.Pose(p=np.asarray(pose.p, dtype=np.float64) + np.array([dx, dy, dz]), q=pose.q)


def at(pose: sapien.Pose, p) -> sapien.Pose:
    """Orientation of `pose` at world position `p`."""
    return sapien.Pose(p=np.asarray(p, dtype=np.float64), q=pose.q)


def carry_tcp(env, arm: int, obj: str, obj_target: sapien.Pose) -> sapien.Pose:
    """TCP pose that brings held object `obj` to `obj_target`, keeping the current grasp offset."""
    return obj_target * env.object_pose(obj).inv() * env.tcp_pose(arm)


# Gripper command for a partial close: finger target 5 mm from the centre, just inside every primitive's
# grip width (rail, handle, meat, camera tabs are 2-5 cm). A full close (-1) drives the fingers with ~25 N
# and at the 20 Hz physics of LiftBarrier/PlaceFood, or against the 1 g camera, they sink through the
# object instead of holding it (measured: 0/5 lifts at -1, 5/5 at -0.2 ... -0.6).
FIRM = -0.4
