"""TakePhoto-rf (4 arms): two hold the camera up, one presents the subject, one presses the shutter (section 6).

Objects (`env.objects`): pedestal and camera as in CameraAlignment (camera mass 10 g); meat 5 g, x in
[0.45, 0.60], y in [-0.40, -0.20], yaw ~178 deg.
Grasps (top-down TCP poses):
  camera_left   arm 0, the camera's -x tab          camera_right  arm 1, the +x tab
  meat          arm 2, meat centre                  button        arm 3, TCP on the shutter button's top face
                                                                  (closed gripper used as a finger)
Targets: camera -> raised 0.15 m; meat -> (arm-2 base x - 0.7, arm-2 base y, meat z + 0.25), i.e. about
(0.3, 0, 0.27) in front of the lens (object pose); press -> a TCP pose: the button grasp 3 cm lower.
Success (RoboFactory's, world-frame button offset not rotated by the camera yaw): button = camera.xy +
(0.035, -0.09); |tcp3.x - button.x| < 0.035 and |tcp3.y - button.y| < 0.035; camera z > 0.2; meat z > 0.2;
tcp2.y - meat.y < 0.08 (one-sided).
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env

from gaudp.sim.assets import (
    CAMERA_BODY_HALF,
    CAMERA_BUTTON,
    CAMERA_BUTTON_HALF_H,
    MEAT_HALF,
)
from gaudp.sim.base import GraspFrame, RoboFactoryEnv, topdown_grasp
from gaudp.sim.spec import ArmSpec, CamSpec, home_with, make_spec
from gaudp.sim.tasks.camera_alignment import build_photo_scene, camera_grasps, place_photo_scene

BUTTON_OFFSET = (0.035, -0.09)
LIFT_HEIGHT = 0.2
_C = dict(near=0.1, far=100.0)

SPEC = make_spec(
    "TakePhoto-rf",
    max_episode_steps=1500,
    sim_freq=100,
    arms=[
        ArmSpec((0.0, -0.85, 0.0), 90.0),
        ArmSpec((0.0, 0.85, 0.0), -90.0),
        ArmSpec((1.0, 0.0, 0.0), 180.0),
        ArmSpec((-0.6, 0.0, 0.0), 0.0, home_with(j4=-3 * np.pi / 8)),
    ],
    cameras=[
        CamSpec(
            "head_camera_agent0", p=(-0.5174, -0.8255, 0.5447), q=(0.97337, -0.02635, 0.14877, 0.17239), **_C
        ),
        CamSpec(
            "head_camera_agent1", p=(0.5623, 0.7857, 0.5553), q=(0.16139, 0.13198, 0.02178, -0.97778), **_C
        ),
        CamSpec(
            "head_camera_agent2", p=(0.8276, -0.7571, 0.5208), q=(0.69272, -0.07461, 0.07242, 0.71367), **_C
        ),
        CamSpec(
            "head_camera_agent3", p=(-0.7042, 0.4585, 0.6063), q=(0.87106, 0.05364, 0.09767, -0.47837), **_C
        ),
        CamSpec(
            "head_camera_global", p=(0.6725, -0.7944, 0.6948), q=(0.42276, -0.25870, 0.12735, 0.85915), **_C
        ),
    ],
    description="Two arms hold a camera up, a third presents the subject, a fourth presses the shutter.",
    label="Take Photo (4)",
    robofactory_length="~170-210 (est.)",
    # success rates (%) the paper reports for this task, by table row
    paper_success={
        "DP3(XYZ)": 9,
        "DP3(XYZ+RGB)": 11,
        "3D Dense Policy": 7,
        "DP": 0,
        "2D Dense Policy": 9,
        "GauDP": 3,
        "w/ unify coor.": 0,
        "w/o prefuse": 0,
        "w/o Image": 0,
        "w/o Gaussian": 0,
        "Local GauDP": 2,
        "LargeDP": 0,
    },
)


@register_env(SPEC.id, max_episode_steps=SPEC.max_episode_steps)
class TakePhotoEnv(RoboFactoryEnv):
    SPEC = SPEC

    def _build_objects(self) -> None:
        build_photo_scene(self, camera_mass=0.01, meat_mass=0.005)

    def _init_objects(self, env_idx: torch.Tensor, b: int) -> None:
        place_photo_scene(self, env_idx, (0.45, -0.4, MEAT_HALF[2] + 0.001), (0.15, 0.2, 0.0))

    def evaluate(self):
        ag = self.agent.agents
        cam, meat = self.camera.pose.p, self.meat.pose.p
        tcp2, tcp3 = ag[2].tcp.pose.p, ag[3].tcp.pose.p
        button = cam[:, :2] + torch.tensor(BUTTON_OFFSET, device=cam.device, dtype=cam.dtype)
        pressed = (torch.abs(tcp3[:, 0] - button[:, 0]) < 0.035) & (
            torch.abs(tcp3[:, 1] - button[:, 1]) < 0.035
        )
        base_z = ag[0].robot.pose.p[:, 2]
        cam_up = cam[:, 2] > base_z + LIFT_HEIGHT
        meat_up = meat[:, 2] > base_z + LIFT_HEIGHT
        presented = (tcp2[:, 1] - meat[:, 1]) < 0.08
        return {
            "button_pressed": pressed,
            "camera_lifted": cam_up,
            "meat_lifted": meat_up,
            "meat_presented": presented,
            "success": pressed & cam_up & meat_up & presented,
        }

    def _grasp_frames(self):
        top = 2 * CAMERA_BODY_HALF[2] + 2 * CAMERA_BUTTON_HALF_H
        return {
            **camera_grasps(),
            "meat": GraspFrame("meat", 2, topdown_grasp((0, 0, 0), (0, 1, 0))),
            "button": GraspFrame("camera", 3, topdown_grasp((*CAMERA_BUTTON, top), (0, 1, 0))),
        }

    def _target_poses(self, env_idx: int) -> dict[str, sapien.Pose]:
        base2 = self.SPEC.arms[2].p
        meat = self.object_pose("meat", env_idx)
        press = self.grasp_pose("button", env_idx)
        return {
            "camera": self._lifted("camera", 0.15, env_idx),
            "meat": sapien.Pose(p=np.array([base2[0] - 0.7, base2[1], meat.p[2] + 0.25]), q=meat.q),
            "press": sapien.Pose(p=press.p - np.array([0.0, 0.0, 0.03]), q=press.q),
        }

    def _solved_layout(self) -> None:
        """Bring the objects to the arms: the button under arm 3's TCP, the meat lifted at arm 2's TCP."""
        ag = self.agent.agents
        tcp2, tcp3 = ag[2].tcp.pose.p, ag[3].tcp.pose.p
        cam = tcp3.clone()
        cam[:, :2] -= torch.tensor(BUTTON_OFFSET, device=cam.device, dtype=cam.dtype)
        cam[:, 2] = LIFT_HEIGHT + 0.05
        self._place(self.camera, cam, self.camera.pose.q)
        meat = tcp2.clone()
        meat[:, 2] = LIFT_HEIGHT + 0.1
        self._place(self.meat, meat, self.meat.pose.q)
