"""PlaceFood-rf expert (RoboFactory `solutions/place_food.py`); both arms move in lockstep unless noted.

1. pre-grasp: arm 1 over the lid handle + 0.20 m, arm 0 over the meat + 0.15 m; 2. descend: both to
their grasps (RoboFactory goes 2 cm below its annotated handle point; the primitive handle's grasp is its
centre, so arm 1 stops there); 3. both close (partially, see common.FIRM); 4. lift: arm 1 +0.30 m, arm 0 +0.15 m; 5. arm 0 alone
carries the meat over the pot opening, 2.5 cm off centre toward itself (the centre is at the edge of its reach;
the 10 cm meat still falls inside the 8 cm inner radius); 6. arm 0 opens for 3 x 20 steps while arm 1 keeps the lid up.
"""

from __future__ import annotations

import numpy as np

from gaudp.experts.solutions.common import FIRM, carry_tcp, shifted

TOWARD_ARM = 0.025  # release this far from the pot centre toward arm 0 (the centre is ~0.81 m from its base)


def solve(env, ex) -> None:
    gm, gl = env.grasp_pose("meat"), env.grasp_pose("lid_handle")
    ex.move({0: shifted(gm, dz=0.15), 1: shifted(gl, dz=0.20)})
    ex.move({0: gm, 1: gl})
    ex.gripper([0, 1], close=True, goal=FIRM)
    ex.move({0: shifted(gm, dz=0.15), 1: shifted(gl, dz=0.30)})
    target = env.target_pose("meat")
    toward = np.asarray(env.SPEC.arms[0].p[:2]) - np.asarray(target.p[:2])
    dx, dy = TOWARD_ARM * toward / np.linalg.norm(toward)
    ex.move({0: carry_tcp(env, 0, "meat", shifted(target, dx=dx, dy=dy))})
    ex.gripper([0], close=False, steps=60)
