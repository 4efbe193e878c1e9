"""LiftBarrier-rf (2 arms): both arms lift one long barrier together.

Objects (`env.objects`):
  barrier  dynamic, 0.1 kg. Local frame: origin at floor level under the rail centre, rail along local x at
           z = 0.074, end posts at x = +-0.255. Placed at yaw ~86 deg, so local x points along world +y
           (local -x end toward arm 0 at y = -0.75).
Grasps (`env.grasp_pose(name)`, TCP pose, top-down, fingers closing across the rail):
  barrier_left   arm 0, local (-0.222, 0, 0.074)
  barrier_right  arm 1, local (+0.222, 0, 0.074)
Targets (`env.target_pose(name)`): barrier -> the barrier raised 0.20 m (RoboFactory's expert lift).
Success: barrier origin z > arm-0 base z + 0.15. There is no grasp check.
"""

from __future__ import annotations

import sapien
import torch
from mani_skill.utils.registration import register_env

from gaudp.sim.assets import BARRIER_GRASP_X, BARRIER_RAIL_Z, build_barrier
from gaudp.sim.base import GraspFrame, RoboFactoryEnv, quat_yaw, topdown_grasp, yaw_quat
from gaudp.sim.spec import ArmSpec, agent_cams, make_spec

BARRIER_YAW = quat_yaw((0.732, 0.007, -0.009, 0.681))  # ~86 deg; RoboFactory's 1-deg tilt is dropped
LIFT_HEIGHT = 0.15

SPEC = make_spec(
    "LiftBarrier-rf",
    max_episode_steps=500,
    sim_freq=20,
    arms=[ArmSpec((0.0, -0.75, 0.0), 90.0), ArmSpec((0.0, 0.75, 0.0), -90.0)],
    cameras=agent_cams(
        ((-0.5, 0.115, 0.4), (0.0, -0.235, 0.1)),
        ((0.5, -0.115, 0.4), (0.0, 0.235, 0.1)),
        global_pose=((0.5389, 0.0328, 0.7419), (0.00133, -0.27876, 0.00043, 0.96036)),
        near=0.01,
    ),
    description="Two arms grasp the two ends of a long barrier and lift it together above 0.15 m.",
    label="Lift Barrier (2)",
    robofactory_length="~100 (est.)",
    # success rates (%) the paper reports for this task, by table row
    paper_success={
        "DP3(XYZ)": 30,
        "DP3(XYZ+RGB)": 31,
        "3D Dense Policy": 28,
        "DP": 9,
        "2D Dense Policy": 3,
        "GauDP": 72,
        "w/ unify coor.": 30,
        "w/o prefuse": 2,
        "w/o Image": 32,
        "w/o Gaussian": 9,
        "Local GauDP": 3,
        "LargeDP": 60,
    },
)


@register_env(SPEC.id, max_episode_steps=SPEC.max_episode_steps)
class LiftBarrierEnv(RoboFactoryEnv):
    SPEC = SPEC

    def _build_objects(self) -> None:
        self.barrier = build_barrier(self.scene)
        self.objects = {"barrier": self.barrier}

    def _init_objects(self, env_idx: torch.Tensor, b: int) -> None:
        p = self._uniform(env_idx, (-0.15, -0.025, 0.001), (0.3, 0.05, 0.0))
        self._place(self.barrier, p, yaw_quat(BARRIER_YAW))

    def evaluate(self):
        base_z = self.agent.agents[0].robot.pose.p[:, 2]
        lifted = self.barrier.pose.p[:, 2] > base_z + LIFT_HEIGHT
        return {"barrier_lifted": lifted, "success": lifted}

    def _grasp_frames(self):
        return {
            "barrier_left": GraspFrame(
                "barrier", 0, topdown_grasp((-BARRIER_GRASP_X, 0, BARRIER_RAIL_Z), (0, 1, 0))
            ),
            "barrier_right": GraspFrame(
                "barrier", 1, topdown_grasp((BARRIER_GRASP_X, 0, BARRIER_RAIL_Z), (0, 1, 0))
            ),
        }

    def _target_poses(self, env_idx: int) -> dict[str, sapien.Pose]:
        return {"barrier": self._lifted("barrier", 0.20, env_idx)}

    def _solved_layout(self) -> None:
        self._raise_objects({"barrier": LIFT_HEIGHT + 0.10})
