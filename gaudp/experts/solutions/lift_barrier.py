"""LiftBarrier-rf expert (RoboFactory `solutions/lift_barrier.py`): both arms grasp the rail ends, close, lift.

1. both arms screw straight to their grasp poses (no pre-grasp); 2. both close (a partial close, see common.FIRM); 3. both +0.20 m in z;
4. a 20-step dwell (RoboFactory's trailing `close_gripper()` on the already-closed arm 0).
"""

from __future__ import annotations

from gaudp.experts.solutions.common import FIRM, shifted


def solve(env, ex) -> None:
    g0, g1 = env.grasp_pose("barrier_left"), env.grasp_pose("barrier_right")
    ex.move({0: g0, 1: g1})
    ex.gripper([0, 1], close=True, goal=FIRM)
    ex.move({0: shifted(g0, dz=0.20), 1: shifted(g1, dz=0.20)})
    ex.hold(20)
