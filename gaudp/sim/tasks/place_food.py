"""PlaceFood-rf (2 arms): arm 1 lifts the pot lid by its handle, arm 0 puts the meat in the pot (section 2).

Objects (`env.objects`):
  pot   kinematic (RoboFactory fixes the pot root). Origin at the pot centre, 0.08 m above the table; floor
        at the table top, rim at world z = 0.13, outer radius 0.09. Yaw ~86 deg.
  lid   dynamic, 0.05 kg, resting on the rim. Origin at the lid's bottom centre; a handle (0.06 x 0.02 x 0.03,
        long along local x) on top, centre at local z = 0.025.
  meat  dynamic box 0.10 x 0.05 x 0.03 (long along local x), 0.5 kg, friction 0.5 / 0.3; origin at its centre.
        Starts at (pot.x, pot.y - 0.25) on the table, yaw ~85 deg (long axis along world y).
Grasps (top-down TCP poses):
  meat        arm 0, meat centre, fingers closing across the short (local y) side
  lid_handle  arm 1, handle centre, fingers closing across the handle (local y)
Targets: meat -> above the pot opening (pot centre xy, 5 cm above the rim); lid -> raised 0.30 m.
Success: meat z < arm-0 base z + 0.1 and |meat.xy - pot.xy| < 0.1 (the meat lies in the pot; lid not checked).
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env

from gaudp.sim.assets import (
    LID_HANDLE_Z,
    MEAT_HALF,
    POT_HEIGHT,
    POT_ORIGIN_Z,
    POT_WALL,
    build_lid,
    build_meat,
    build_pot,
)
from gaudp.sim.base import GraspFrame, RoboFactoryEnv, quat_yaw, topdown_grasp, yaw_quat
from gaudp.sim.spec import ArmSpec, agent_cams, home_with, make_spec

POT_YAW = np.deg2rad(86.0)
MEAT_YAW = quat_yaw((0.733, 0.082, -0.011, 0.675))  # ~85 deg; RoboFactory's 6-7 deg tilt is dropped
_Q = home_with(j4=-3 * np.pi / 4)

SPEC = make_spec(
    "PlaceFood-rf",
    max_episode_steps=500,
    sim_freq=20,
    arms=[ArmSpec((0.0, -0.75, 0.0), 90.0, _Q), ArmSpec((0.0, 0.75, 0.0), -90.0, _Q)],
    cameras=agent_cams(
        ((-0.5, 0.115, 0.4), (0.0, -0.235, 0.1)),
        ((0.5, -0.115, 0.4), (0.0, 0.235, 0.1)),
        global_pose=((0.5389, 0.0328, 0.7419), (0.00133, -0.27876, 0.00043, 0.96036)),
        near=0.1,
    ),
    description="One arm lifts the pot lid by its handle while the other puts the meat into the pot.",
    label="Place Food (2)",
    robofactory_length="~200-230 (est.)",
    # success rates (%) the paper reports for this task, by table row
    paper_success={
        "DP3(XYZ)": 21,
        "DP3(XYZ+RGB)": 25,
        "3D Dense Policy": 18,
        "DP": 12,
        "2D Dense Policy": 2,
        "GauDP": 15,
        "w/ unify coor.": 1,
        "w/o prefuse": 4,
        "w/o Image": 7,
        "w/o Gaussian": 12,
        "Local GauDP": 12,
        "LargeDP": 12,
    },
)


@register_env(SPEC.id, max_episode_steps=SPEC.max_episode_steps)
class PlaceFoodEnv(RoboFactoryEnv):
    SPEC = SPEC

    def _build_objects(self) -> None:
        self.pot = build_pot(self.scene)
        self.lid = build_lid(self.scene)
        self.meat = build_meat(self.scene, mass=0.5, friction=(0.5, 0.3))
        self.objects = {"pot": self.pot, "lid": self.lid, "meat": self.meat}

    def _init_objects(self, env_idx: torch.Tensor, b: int) -> None:
        pot_p = self._uniform(env_idx, (-0.15, 0.05, POT_ORIGIN_Z), (0.3, 0.0, 0.0))
        self._place(self.pot, pot_p, yaw_quat(POT_YAW))
        lid_p = pot_p.clone()
        lid_p[:, 2] = POT_HEIGHT + 0.0005
        self._place(self.lid, lid_p, yaw_quat(POT_YAW))
        meat_p = pot_p.clone()
        meat_p[:, 1] -= 0.25
        meat_p[:, 2] = MEAT_HALF[2] + 0.001
        self._place(self.meat, meat_p, yaw_quat(MEAT_YAW))

    def evaluate(self):
        base_z = self.agent.agents[0].robot.pose.p[:, 2]
        meat, pot = self.meat.pose.p, self.pot.pose.p
        low = meat[:, 2] < base_z + 0.1
        inside = torch.linalg.norm(meat[:, :2] - pot[:, :2], dim=1) < 0.1
        return {"meat_low": low, "meat_in_pot_xy": inside, "success": low & inside}

    def _grasp_frames(self):
        return {
            "meat": GraspFrame("meat", 0, topdown_grasp((0, 0, 0), (0, 1, 0))),
            "lid_handle": GraspFrame("lid", 1, topdown_grasp((0, 0, LID_HANDLE_Z), (0, 1, 0))),
        }

    def _target_poses(self, env_idx: int) -> dict[str, sapien.Pose]:
        pot = self.object_pose("pot", env_idx)
        meat = self.object_pose("meat", env_idx)
        above = np.array([pot.p[0], pot.p[1], POT_HEIGHT + 0.05])
        return {"meat": sapien.Pose(p=above, q=meat.q), "lid": self._lifted("lid", 0.30, env_idx)}

    def _solved_layout(self) -> None:
        p = self.pot.pose.p.clone()
        p[:, 2] = POT_WALL + MEAT_HALF[2] + 0.001
        self._place(self.meat, p, self.meat.pose.q)
