"""CameraAlignment-rf expert (RoboFactory `solutions/camera_alignment.py`).

1. all three arms screw to their grasps at once (camera ends for arms 0 and 1, the meat for arm 2); arms 0/1
stop 5 cm above their tabs first and descend: the 1 g camera is knocked off the pedestal by a diagonal approach;
2. close: RoboFactory closes only arm 2 and lets arms 0/1 carry the 1 g camera by contact; with primitive
grip tabs closing all three is the robust option, same 20 steps; 3. all lift together:
arms 0 and 1 by +0.15 m, arm 2 by +0.25 m. The camera is also slid to world y = 0 while it rises: with the
pedestal at |y| = 0.1 the far arm's tab sits ~0.8 m from its base and a pure 0.15 m lift leaves its reach
(success only tests the heights).
"""

from __future__ import annotations

from gaudp.experts.solutions.common import FIRM, shifted

PRE = 0.05  # pre-grasp height over the camera tabs


def solve(env, ex) -> None:
    g0, g1, g2 = env.grasp_pose("camera_left"), env.grasp_pose("camera_right"), env.grasp_pose("meat")
    ex.move({0: shifted(g0, dz=PRE), 1: shifted(g1, dz=PRE), 2: g2})
    ex.move({0: g0, 1: g1})
    ex.gripper([0, 1, 2], close=True, goal=FIRM)
    dy = -float(env.object_pose("camera").p[1])
    ex.move({0: shifted(g0, dy=dy, dz=0.15), 1: shifted(g1, dy=dy, dz=0.15), 2: shifted(g2, dz=0.25)})
