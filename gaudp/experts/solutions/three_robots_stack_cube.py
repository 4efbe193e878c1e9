"""ThreeRobotsStackCube-rf expert (RoboFactory `solutions/three_robots_stack_cube.py`).

1. all three arms straight to their OBB grasps; 2. all close; 3. all +0.50 m together; 4. arm 0 sets A
on the goal (5 mm above resting), opens, returns to its lifted pose; 5. arm 1 brings B 1 cm above resting
on A, opens, returns; 6. arm 2 brings C 1 cm above resting on B, opens; 7. all grippers open 20 more steps.
A goes to goal + 5 cm in world x as in RoboFactory (its stack-pose quirk), which is what keeps the top of the
tower within arm 2's reach (base at x = 0.8); it is set down 5 mm above resting instead of pressed to z = 0.001.
"""

from __future__ import annotations

from gaudp.experts.solutions.common import carry_tcp, shifted


def solve(env, ex) -> None:
    names = ("cubeA", "cubeB", "cubeC")
    grasps = [env.grasp_pose(n) for n in names]
    ex.move(dict(enumerate(grasps)))
    ex.gripper([0, 1, 2], close=True)
    lifted = [shifted(g, dz=0.50) for g in grasps]
    ex.move(dict(enumerate(lifted)))
    drop = (0.005, 0.01, 0.01)
    for arm, name in enumerate(names):
        dx = 0.05 if name == "cubeA" else 0.0
        ex.move({arm: carry_tcp(env, arm, name, shifted(env.target_pose(name), dx=dx, dz=drop[arm]))})
        ex.gripper([arm], close=False)
        if arm < 2:
            ex.move({arm: lifted[arm]})
    ex.gripper([0, 1, 2], close=False)
