"""ThreeRobotsStackCube-rf (3 arms): a three-cube tower on the goal, A (bottom), B, C (top) (section 5).

Objects (`env.objects`): cubeA (blue, arm 0), cubeB (green, arm 1), cubeC (red, arm 2), 4 cm cubes with random
yaw; goal_region (visual disk, radius 0.12) fixed at (-0.05, 0).
Grasps: cubeA (arm 0), cubeB (arm 1), cubeC (arm 2): top-down OBB grasps at the cube centres.
Targets (object poses): cubeA -> on the goal centre; cubeB -> on cubeA; cubeC -> on cubeB.
Success: B on A, C on B, |B.xy - goal| < 0.12, |C.xy - goal| < 0.12, and no cube grasped: A by arm 0, B by arm 1,
C by arm 0 (RoboFactory's check, kept) and also by arm 2 (the arm that actually carries C; added here).
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env

from gaudp.sim.assets import BLUE, CUBE_HALF, GREEN, RED, build_cube, build_goal
from gaudp.sim.base import CUBE_SIZE, GraspFrame, RoboFactoryEnv, is_stacked
from gaudp.sim.spec import ArmSpec, CamSpec, make_spec

GOAL_RADIUS = 0.12
GOAL_P = (-0.05, 0.0, 0.001)
GOAL_Q = (0.0, 0.7071068, 0.0, 0.7071068)
_LOOK = dict(eye=(-0.5, 0.0, 0.4), target=(0.0, 0.0, 0.1), near=0.01, far=10.0)

SPEC = make_spec(
    "ThreeRobotsStackCube-rf",
    max_episode_steps=800,
    sim_freq=100,
    arms=[ArmSpec((0.0, -0.8, 0.0), 90.0), ArmSpec((0.0, 0.8, 0.0), -90.0), ArmSpec((0.8, 0.0, 0.0), 180.0)],
    cameras=[CamSpec(f"head_camera_agent{i}", **_LOOK) for i in range(3)]
    + [CamSpec("head_camera_global", **_LOOK)],
    description="Three arms build a tower on the goal: blue at the bottom, green in the middle, red on top.",
    label="Stack Cube (3)",
    robofactory_length="450 (445-456, measured)",
    # success rates (%) the paper reports for this task, by table row
    paper_success={
        "DP3(XYZ)": 0,
        "DP3(XYZ+RGB)": 0,
        "3D Dense Policy": 0,
        "DP": 0,
        "2D Dense Policy": 0,
        "GauDP": 0,
        "w/ unify coor.": 0,
        "w/o prefuse": 0,
        "w/o Image": 0,
        "w/o Gaussian": 0,
        "Local GauDP": 0,
        "LargeDP": 0,
    },
)


@register_env(SPEC.id, max_episode_steps=SPEC.max_episode_steps)
class ThreeRobotsStackCubeEnv(RoboFactoryEnv):
    SPEC = SPEC

    def _build_objects(self) -> None:
        self.cubeA = build_cube(self.scene, "cubeA", BLUE, (1.0, 0.0, 0.02))
        self.cubeB = build_cube(self.scene, "cubeB", GREEN, (-1.0, 0.0, 0.02))
        self.cubeC = build_cube(self.scene, "cubeC", RED, (0.0, 1.0, 0.02))
        self.goal_region = build_goal(self.scene, "goal_region", GOAL_RADIUS)
        self.objects = {
            "cubeA": self.cubeA,
            "cubeB": self.cubeB,
            "cubeC": self.cubeC,
            "goal_region": self.goal_region,
        }

    def _init_objects(self, env_idx: torch.Tensor, b: int) -> None:
        self._place(self.goal_region, torch.tensor([GOAL_P] * b), GOAL_Q)
        for cube, low in (
            (self.cubeA, (-0.025, -0.165)),
            (self.cubeB, (-0.025, 0.115)),
            (self.cubeC, (0.185, -0.05)),
        ):
            self._place(
                cube,
                self._uniform(env_idx, (*low, CUBE_HALF), (0.05, 0.05, 0.0)),
                self._random_yaw_quats(env_idx),
            )

    def evaluate(self):
        a, bb, c = self.cubeA.pose.p, self.cubeB.pose.p, self.cubeC.pose.p
        goal = self.goal_region.pose.p[:, :2]
        b_on_a, c_on_b = is_stacked(bb, a), is_stacked(c, bb)
        b_goal = torch.linalg.norm(bb[:, :2] - goal, dim=1) < GOAL_RADIUS
        c_goal = torch.linalg.norm(c[:, :2] - goal, dim=1) < GOAL_RADIUS
        ag = self.agent.agents
        a_gr, b_gr = ag[0].is_grasping(self.cubeA), ag[1].is_grasping(self.cubeB)
        c_gr = ag[0].is_grasping(self.cubeC) | ag[2].is_grasping(self.cubeC)
        ok = b_on_a & c_on_b & b_goal & c_goal & ~a_gr & ~b_gr & ~c_gr
        return {
            "is_cubeB_on_cubeA": b_on_a,
            "is_cubeC_on_cubeB": c_on_b,
            "cubeB_on_goal": b_goal,
            "cubeC_on_goal": c_goal,
            "is_cubeA_grasped": a_gr,
            "is_cubeB_grasped": b_gr,
            "is_cubeC_grasped": c_gr,
            "success": ok,
        }

    def _grasp_frames(self):
        return {n: GraspFrame(n, i, kind="cube") for i, n in enumerate(("cubeA", "cubeB", "cubeC"))}

    def _target_poses(self, env_idx: int) -> dict[str, sapien.Pose]:
        a = self.object_pose("cubeA", env_idx)
        b = self.object_pose("cubeB", env_idx)
        up = np.array([0.0, 0.0, CUBE_SIZE])
        return {
            "cubeA": sapien.Pose(p=np.array([GOAL_P[0], GOAL_P[1], CUBE_HALF]), q=a.q),
            "cubeB": sapien.Pose(p=a.p + up, q=a.q),
            "cubeC": sapien.Pose(p=b.p + up, q=b.q),
        }

    def _solved_layout(self) -> None:
        p = self.goal_region.pose.p.clone()
        q = self.cubeA.pose.q
        for k, cube in enumerate((self.cubeA, self.cubeB, self.cubeC)):
            p = p.clone()
            p[:, 2] = CUBE_HALF + k * CUBE_SIZE
            self._place(cube, p, q)
