"""TwoRobotsStackCube-rf (2 arms): arm 0 puts cubeA on the goal, arm 1 stacks cubeB on it (section 3).

Objects (`env.objects`): cubeA (blue, arm 0), cubeB (green, arm 1), 4 cm cubes, origin at the centre, random
yaw; goal_region (visual-only red/white disk, radius 0.11, on the table at x in [0.05, 0.15], y = 0).
Grasps: cubeA (arm 0), cubeB (arm 1): top-down at the cube centre, closing along the cube face axis closest to
the arm's current TCP y (RoboFactory's OBB rule).
Targets (object poses): cubeA -> resting on the goal centre; cubeB -> resting on cubeA, same yaw as cubeA.
(RoboFactory's expert instead presses A down at goal + 5 cm in world x; success only needs |A - goal| < 0.11.)
Success: B on A (xy <= 0.0333, z gap 0.04 +- 0.005), |A.xy - goal.xy| < 0.11, A not grasped by arm 0,
B not grasped by arm 1.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env

from gaudp.sim.assets import BLUE, CUBE_HALF, GREEN, build_cube, build_goal
from gaudp.sim.base import CUBE_SIZE, GraspFrame, RoboFactoryEnv, is_stacked
from gaudp.sim.spec import ArmSpec, agent_cams, make_spec

GOAL_RADIUS = 0.11
GOAL_Q = (0.0, 0.7071068, 0.0, 0.7071068)  # turns the target disk's normal (local x) to world z

SPEC = make_spec(
    "TwoRobotsStackCube-rf",
    max_episode_steps=500,
    sim_freq=100,
    arms=[ArmSpec((0.0, -0.75, 0.0), 90.0), ArmSpec((0.0, 0.75, 0.0), -90.0)],
    cameras=agent_cams(
        ((-0.5, 0.115, 0.4), (0.0, -0.235, 0.1)),
        ((0.5, -0.115, 0.4), (0.0, 0.235, 0.1)),
        global_pose=((0.5539, 0.0885, 0.4771), (0.01904, 0.18391, 0.00351, -0.98275)),
        near=0.01,
    ),
    description="Arm 0 places the blue cube on the goal; arm 1 stacks the green cube on top of it.",
    label="Stack Cube (2)",
    robofactory_length="257 (237-272, measured)",
    # success rates (%) the paper reports for this task, by table row
    paper_success={
        "DP3(XYZ)": 1,
        "DP3(XYZ+RGB)": 1,
        "3D Dense Policy": 0,
        "DP": 6,
        "2D Dense Policy": 0,
        "GauDP": 2,
        "w/ unify coor.": 8,
        "w/o prefuse": 0,
        "w/o Image": 0,
        "w/o Gaussian": 6,
        "Local GauDP": 0,
        "LargeDP": 4,
    },
)


@register_env(SPEC.id, max_episode_steps=SPEC.max_episode_steps)
class TwoRobotsStackCubeEnv(RoboFactoryEnv):
    SPEC = SPEC

    def _build_objects(self) -> None:
        self.cubeA = build_cube(self.scene, "cubeA", BLUE, (1.0, 0.0, 0.02))
        self.cubeB = build_cube(self.scene, "cubeB", GREEN, (-1.0, 0.0, 0.02))
        self.goal_region = build_goal(self.scene, "goal_region", GOAL_RADIUS)
        self.objects = {"cubeA": self.cubeA, "cubeB": self.cubeB, "goal_region": self.goal_region}

    def _init_objects(self, env_idx: torch.Tensor, b: int) -> None:
        self._place(self.goal_region, self._uniform(env_idx, (0.05, 0.0, 0.001), (0.1, 0.0, 0.0)), GOAL_Q)
        self._place(
            self.cubeA,
            self._uniform(env_idx, (-0.05, -0.2, CUBE_HALF), (0.1, 0.1, 0.0)),
            self._random_yaw_quats(env_idx),
        )
        self._place(
            self.cubeB,
            self._uniform(env_idx, (-0.05, 0.1, CUBE_HALF), (0.1, 0.1, 0.0)),
            self._random_yaw_quats(env_idx),
        )

    def evaluate(self):
        a, bb = self.cubeA.pose.p, self.cubeB.pose.p
        b_on_a = is_stacked(bb, a)
        a_on_goal = torch.linalg.norm(a[:, :2] - self.goal_region.pose.p[:, :2], dim=1) < GOAL_RADIUS
        a_grasped = self.agent.agents[0].is_grasping(self.cubeA)
        b_grasped = self.agent.agents[1].is_grasping(self.cubeB)
        return {
            "is_cubeB_on_cubeA": b_on_a,
            "cubeA_on_goal": a_on_goal,
            "is_cubeA_grasped": a_grasped,
            "is_cubeB_grasped": b_grasped,
            "success": b_on_a & a_on_goal & ~a_grasped & ~b_grasped,
        }

    def _grasp_frames(self):
        return {"cubeA": GraspFrame("cubeA", 0, kind="cube"), "cubeB": GraspFrame("cubeB", 1, kind="cube")}

    def _target_poses(self, env_idx: int) -> dict[str, sapien.Pose]:
        goal = self.object_pose("goal_region", env_idx)
        a = self.object_pose("cubeA", env_idx)
        return {
            "cubeA": sapien.Pose(p=np.array([goal.p[0], goal.p[1], CUBE_HALF]), q=a.q),
            "cubeB": sapien.Pose(p=a.p + np.array([0.0, 0.0, CUBE_SIZE]), q=a.q),
        }

    def _solved_layout(self) -> None:
        p = self.goal_region.pose.p.clone()
        p[:, 2] = CUBE_HALF
        self._place(self.cubeA, p, self.cubeA.pose.q)
        p = p.clone()
        p[:, 2] += CUBE_SIZE
        self._place(self.cubeB, p, self.cubeA.pose.q)
