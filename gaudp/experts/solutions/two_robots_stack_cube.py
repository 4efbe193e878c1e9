"""TwoRobotsStackCube-rf expert (RoboFactory `solutions/two_robots_stack_cube.py`).

1. both arms to their OBB grasp 2 cm lower (RoboFactory's dip; clamped 5 mm above the table here);
2. both up to the cube centre; 3. both close; 4. both +0.20 m; 5. arm 0 carries A over the goal and
lowers it to 5 mm above resting height (RoboFactory presses the TCP to z = 0.001 at goal + 5 cm x; the
task only needs |A - goal| < 0.11, so the cube is set down on the goal centre instead); 6. arm 0 opens;
7. arm 0 returns to its lifted pose; 8. arm 1 brings B 1 cm above resting on A; 9. arm 1 opens.
"""

from __future__ import annotations

from gaudp.experts.solutions.common import carry_tcp, shifted


def solve(env, ex) -> None:
    ga, gb = env.grasp_pose("cubeA"), env.grasp_pose("cubeB")
    dip = lambda g: shifted(g, dz=max(-0.02, 0.005 - float(g.p[2])))  # noqa: E731
    ex.move({0: dip(ga), 1: dip(gb)})
    ex.move({0: ga, 1: gb})
    ex.gripper([0, 1], close=True)
    lift_a, lift_b = shifted(ga, dz=0.20), shifted(gb, dz=0.20)
    ex.move({0: lift_a, 1: lift_b})
    ex.move({0: carry_tcp(env, 0, "cubeA", shifted(env.target_pose("cubeA"), dz=0.005))})
    ex.gripper([0], close=False)
    ex.move({0: lift_a})
    ex.move({1: carry_tcp(env, 1, "cubeB", shifted(env.target_pose("cubeB"), dz=0.01))})
    ex.gripper([1], close=False)
