"""CameraAlignment-rf (3 arms): arms 0 and 1 raise a camera by its two ends, arm 2 raises the subject (section 4).

Objects (`env.objects`):
  pedestal  kinematic grey cube, half-size 0.06, centre at z = 0.03 (top at z = 0.09); x in [-0.05, 0.05],
            y in [-0.1, 0.1].
  camera    dynamic, 1 g. Origin at the bottom centre, sitting on the pedestal; body 0.24 x 0.08 x 0.09 long along
            local x, lens on the local -y face, grip tabs at local x = -+0.145 (z = 0.045), shutter button on top at
            local (-0.09, -0.035). Yaw ~88 deg: local x -> world +y, the lens faces world +x (the subject).
  meat      dynamic box 0.10 x 0.05 x 0.03, 0.1 kg; x in [0.3, 0.4], y in [-0.05, 0.05], yaw ~178 deg.
Grasps (top-down TCP poses):
  camera_left   arm 0, the -x tab (world -y end), closing along local y
  camera_right  arm 1, the +x tab (world +y end), closing along local y
  meat          arm 2, meat centre, closing across its short side
Targets: camera -> raised 0.15 m; meat -> raised 0.25 m (RoboFactory's expert lifts).
Success: camera origin z > 0.20 and meat origin z > 0.20 (relative to arm 0's base z). No grasp check.
"""

from __future__ import annotations

import sapien
import torch
from mani_skill.utils.registration import register_env

from gaudp.sim.assets import (
    CAMERA_TAB_X,
    CAMERA_TAB_Y,
    CAMERA_TAB_Z,
    MEAT_HALF,
    PEDESTAL_HALF,
    build_meat,
    build_pedestal,
    build_photo_camera,
)
from gaudp.sim.base import GraspFrame, RoboFactoryEnv, quat_yaw, topdown_grasp, yaw_quat
from gaudp.sim.spec import ArmSpec, agent_cams, make_spec

CAMERA_YAW = quat_yaw((0.718, 0.012, 0.015, 0.696))  # ~88 deg
MEAT_YAW = quat_yaw((0.014, 0.065, 0.052, 0.996))  # ~178 deg
PEDESTAL_Z = PEDESTAL_HALF / 2  # half sunk into the table
PEDESTAL_TOP = PEDESTAL_Z + PEDESTAL_HALF
LIFT_HEIGHT = 0.20

SPEC = make_spec(
    "CameraAlignment-rf",
    max_episode_steps=1500,
    sim_freq=100,
    arms=[
        ArmSpec((0.0, -0.85, 0.0), 90.0),
        ArmSpec((0.0, 0.85, 0.0), -90.0),
        ArmSpec((1.0, 0.0, 0.0), 180.0),
    ],
    cameras=agent_cams(
        ((-0.5, 0.0, 0.4), (0.0, 0.0, 0.1)),
        ((-0.5, 0.0, 0.4), (0.0, 0.0, 0.1)),
        ((0.165, -0.5, 0.4), (0.485, 0.0, 0.1)),
        global_pose=((0.4184, 0.4652, 0.4927), (0.43566, 0.24982, 0.12724, -0.85534)),
        near=0.1,
    ),
    description="Two arms lift a camera by its ends while a third lifts the subject in front of it.",
    label="Align Camera (3)",
    robofactory_length="~85-110 (est.)",
    # success rates (%) the paper reports for this task, by table row
    paper_success={
        "DP3(XYZ)": 3,
        "DP3(XYZ+RGB)": 18,
        "3D Dense Policy": 0,
        "DP": 3,
        "2D Dense Policy": 0,
        "GauDP": 26,
        "w/ unify coor.": 26,
        "w/o prefuse": 1,
        "w/o Image": 28,
        "w/o Gaussian": 3,
        "Local GauDP": 15,
        "LargeDP": 29,
    },
)


def camera_grasps() -> dict[str, GraspFrame]:
    """The two end grasps on the photo camera (shared with TakePhoto)."""
    return {
        "camera_left": GraspFrame(
            "camera", 0, topdown_grasp((-CAMERA_TAB_X, CAMERA_TAB_Y, CAMERA_TAB_Z), (0, 1, 0))
        ),
        "camera_right": GraspFrame(
            "camera", 1, topdown_grasp((CAMERA_TAB_X, CAMERA_TAB_Y, CAMERA_TAB_Z), (0, 1, 0))
        ),
    }


def place_camera_on_pedestal(env: RoboFactoryEnv, env_idx: torch.Tensor, pedestal, camera) -> torch.Tensor:
    """Pedestal from the seeded RNG, camera snapped onto its top (RoboFactory overwrites the camera's own draw)."""
    ped = env._uniform(env_idx, (-0.05, -0.1, PEDESTAL_Z), (0.1, 0.2, 0.0))
    env._place(pedestal, ped, (1.0, 0.0, 0.0, 0.0))
    cam = ped.clone()
    cam[:, 2] = PEDESTAL_TOP + 0.0005
    env._place(camera, cam, yaw_quat(CAMERA_YAW))
    return cam


def build_photo_scene(env: RoboFactoryEnv, camera_mass: float, meat_mass: float) -> None:
    """The pedestal, the photo camera and the meat, which CameraAlignment-rf and TakePhoto-rf share (their
    masses differ as RoboFactory's do), as env.pedestal / camera / meat and env.objects."""
    env.pedestal = build_pedestal(env.scene)
    env.camera = build_photo_camera(env.scene, mass=camera_mass)
    env.meat = build_meat(env.scene, mass=meat_mass, friction=(0.3, 0.3))
    env.objects = {"pedestal": env.pedestal, "camera": env.camera, "meat": env.meat}


def place_photo_scene(
    env: RoboFactoryEnv,
    env_idx: torch.Tensor,
    meat_low: tuple[float, float, float],
    meat_span: tuple[float, float, float],
) -> None:
    """The camera on its pedestal, then the meat drawn uniformly in [meat_low, meat_low + meat_span] (in this
    order: the seeded draws are the same as each task's own)."""
    place_camera_on_pedestal(env, env_idx, env.pedestal, env.camera)
    env._place(env.meat, env._uniform(env_idx, meat_low, meat_span), yaw_quat(MEAT_YAW))


@register_env(SPEC.id, max_episode_steps=SPEC.max_episode_steps)
class CameraAlignmentEnv(RoboFactoryEnv):
    SPEC = SPEC

    def _build_objects(self) -> None:
        build_photo_scene(self, camera_mass=0.001, meat_mass=0.1)

    def _init_objects(self, env_idx: torch.Tensor, b: int) -> None:
        place_photo_scene(self, env_idx, (0.3, -0.05, MEAT_HALF[2] + 0.001), (0.1, 0.1, 0.0))

    def evaluate(self):
        base_z = self.agent.agents[0].robot.pose.p[:, 2]
        cam_up = self.camera.pose.p[:, 2] > base_z + LIFT_HEIGHT
        meat_up = self.meat.pose.p[:, 2] > base_z + LIFT_HEIGHT
        return {"camera_lifted": cam_up, "meat_lifted": meat_up, "success": cam_up & meat_up}

    def _grasp_frames(self):
        return {**camera_grasps(), "meat": GraspFrame("meat", 2, topdown_grasp((0, 0, 0), (0, 1, 0)))}

    def _target_poses(self, env_idx: int) -> dict[str, sapien.Pose]:
        return {"camera": self._lifted("camera", 0.15, env_idx), "meat": self._lifted("meat", 0.25, env_idx)}

    def _solved_layout(self) -> None:
        self._raise_objects({"camera": LIFT_HEIGHT + 0.05, "meat": LIFT_HEIGHT + 0.10})
