"""TakePhoto-rf expert (RoboFactory `solutions/take_photo.py`).

1. arms 0/1 to 5 cm over the camera ends (a diagonal approach knocks the 10 g camera off its pedestal; they
descend in stage 2) and arm 2 over the meat + 0.10 m, together; 2. arm 2 descends 0.10 m (arms 0/1 with it);
3. arm 2 closes (arms 0/1 close on the grip tabs in the same 20 steps; RoboFactory leaves them open);
4. arms 0/1 +0.15 m while arm 2 carries the meat in front of the lens, together; 5. arm 3 closes its empty
gripper into a finger; 6. arm 3 to the button, computed from the camera's current (lifted) pose;
7. arm 3 presses 3 cm down. As in CameraAlignment the camera is slid to world y = 0 while it rises, which keeps
the far arm within reach and puts the lens in line with the presented meat.
"""

from __future__ import annotations

from gaudp.experts.solutions.camera_alignment import PRE
from gaudp.experts.solutions.common import FIRM, carry_tcp, shifted


def solve(env, ex) -> None:
    g0, g1, gm = env.grasp_pose("camera_left"), env.grasp_pose("camera_right"), env.grasp_pose("meat")
    ex.move({0: shifted(g0, dz=PRE), 1: shifted(g1, dz=PRE), 2: shifted(gm, dz=0.10)})
    ex.move({0: g0, 1: g1, 2: gm})
    ex.gripper([0, 1, 2], close=True, goal=FIRM)
    dy = -float(env.object_pose("camera").p[1])
    ex.move(
        {
            0: shifted(g0, dy=dy, dz=0.15),
            1: shifted(g1, dy=dy, dz=0.15),
            2: carry_tcp(env, 2, "meat", env.target_pose("meat")),
        }
    )
    ex.gripper([3], close=True)
    ex.move({3: env.grasp_pose("button")})
    ex.move({3: env.target_pose("press")})
