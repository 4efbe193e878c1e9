"""The shared RoboFactory env: arms, table scene, cameras, seeded layouts and the grasp/target API.

A task subclass sets SPEC (gaudp.sim.spec.TaskSpec) and implements `_build_objects`, `_init_objects`,
`evaluate`, `_grasp_frames`, `_target_poses` and `_solved_layout`. Randomness comes only from ManiSkill's
seeded `_batched_episode_rng`, so `reset(seed=s)` reproduces a layout exactly, and nothing here depends on
the render profile, so `fast` and `paper` give the same layouts and physics.

Grasp frames are TCP poses (`panda_hand_tcp`): TCP z = approach direction, TCP y = finger-closing direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch
from mani_skill.agents.robots.panda import Panda
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import GPUMemoryConfig, SimConfig

from gaudp.errors import BadInputError
from gaudp.sim.assets import build_table
from gaudp.sim.profiles import RenderProfile, get_profile
from gaudp.sim.robots import register_lowpoly_panda
from gaudp.sim.spec import CamSpec, TaskSpec

FLIP_Z = sapien.Pose(q=[0.0, 0.0, 0.0, 1.0])  # 180 degrees about the TCP approach axis (same grasp, mirrored)


def yaw_quat(yaw: float) -> list[float]:
    """wxyz quaternion of a rotation by `yaw` radians about +z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def quat_yaw(q) -> float:
    """The yaw (radians about +z) of a wxyz quaternion, ignoring small tilts."""
    w, x, y, z = (float(v) for v in q)
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def topdown_grasp(center, closing) -> sapien.Pose:
    """TCP pose approaching straight down (world -z) with the fingers closing along `closing` (horizontal)."""
    c = np.asarray(closing, dtype=np.float64)
    c[2] = 0.0
    c /= np.linalg.norm(c)
    return Panda.build_grasp_pose(np.array([0.0, 0.0, -1.0]), c, np.asarray(center, dtype=np.float64))


def camera_pose(cam: CamSpec):
    if cam.eye is not None:
        return sapien_utils.look_at(eye=list(cam.eye), target=list(cam.target))
    return sapien.Pose(p=list(cam.p), q=list(cam.q))


@dataclass(frozen=True)
class GraspFrame:
    """A grasp on object `obj` by arm `arm`: `local` is the TCP pose in the object's frame.

    kind "cube": `local` is ignored and the OBB rule is used instead (top-down at the centre, closing along
    the cube face axis best aligned with the arm's current TCP y), as RoboFactory's cube grasps do.
    """

    obj: str
    arm: int
    local: sapien.Pose | None = None
    kind: str = "fixed"


def sp(pose: Pose, i: int = 0) -> sapien.Pose:
    """Row `i` of a batched ManiSkill Pose as a sapien.Pose (CPU numpy)."""
    return sapien.Pose(
        p=pose.p[i].detach().cpu().numpy().astype(np.float64),
        q=pose.q[i].detach().cpu().numpy().astype(np.float64),
    )


class RoboFactoryEnv(BaseEnv):
    SPEC: TaskSpec
    SUPPORTED_ROBOTS = None
    SUPPORTED_REWARD_MODES = ("none", "sparse", "dense", "normalized_dense")

    def __init__(self, *args, render_profile: str | RenderProfile = "fast", robot_uids=None, **kwargs):
        self.profile = get_profile(render_profile)
        if self.profile.robot_uid == "panda_lowpoly":
            register_lowpoly_panda()
        if robot_uids is None:
            robot_uids = tuple([self.profile.robot_uid] * self.SPEC.num_arms)
        kwargs.setdefault("control_mode", "pd_joint_pos")
        kwargs.setdefault("reward_mode", "none")
        self.objects: dict = {}
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # -- configuration ------------------------------------------------------------------------------------
    @property
    def _default_sim_config(self):
        return SimConfig(
            sim_freq=self.SPEC.sim_freq,
            control_freq=self.SPEC.control_freq,
            gpu_memory_config=GPUMemoryConfig(
                found_lost_pairs_capacity=2**25, max_rigid_patch_count=2**19, max_rigid_contact_count=2**21
            ),
        )

    @property
    def _default_sensor_configs(self):
        pr = self.profile
        return [
            CameraConfig(
                c.uid, camera_pose(c), pr.width, pr.height, c.fovy, c.near, c.far, shader_pack=pr.shader
            )
            for c in self.SPEC.cameras
        ]

    @property
    def _default_human_render_camera_configs(self):
        cam = self.SPEC.cameras[-1]
        pr = self.profile
        return CameraConfig(
            "render_camera",
            camera_pose(cam),
            2 * pr.width,
            2 * pr.height,
            cam.fovy,
            0.01,
            100,
            shader_pack=pr.shader,
        )

    # -- building -----------------------------------------------------------------------------------------
    def _load_agent(self, options: dict):
        poses = [sapien.Pose(p=list(a.p), q=yaw_quat(np.deg2rad(a.yaw_deg))) for a in self.SPEC.arms]
        super()._load_agent(options, poses)

    def _load_scene(self, options: dict):
        self.table, self.ground = build_table(self.scene)
        self._build_objects()

    def _build_objects(self) -> None:
        raise NotImplementedError

    # -- episodes -----------------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            for agent, arm in zip(self.agent.agents, self.SPEC.arms, strict=True):
                agent.reset(torch.tensor(arm.qpos, dtype=torch.float32).expand(b, -1))
                agent.robot.set_pose(sapien.Pose(p=list(arm.p), q=yaw_quat(np.deg2rad(arm.yaw_deg))))
            self._init_objects(env_idx, b)

    def _init_objects(self, env_idx: torch.Tensor, b: int) -> None:
        raise NotImplementedError

    def _uniform(self, env_idx: torch.Tensor, low, span) -> torch.Tensor:
        """RoboFactory's one-sided draw p = low + span * U[0,1)^3, from the seeded episode RNG. (b, 3)."""
        u = self._batched_episode_rng[env_idx].rand(3)
        out = np.asarray(low, dtype=np.float64) + np.asarray(span, dtype=np.float64) * u
        return torch.as_tensor(out, dtype=torch.float32, device=self.device).reshape(len(env_idx), 3)

    def _random_yaw_quats(self, env_idx: torch.Tensor) -> torch.Tensor:
        """Uniform yaw in [0, 2 pi) from the seeded episode RNG, as wxyz quaternions (b, 4)."""
        yaw = torch.as_tensor(
            self._batched_episode_rng[env_idx].rand() * 2 * np.pi, dtype=torch.float32, device=self.device
        ).reshape(-1)
        q = torch.zeros(len(yaw), 4, device=self.device)
        q[:, 0] = torch.cos(yaw / 2)
        q[:, 3] = torch.sin(yaw / 2)
        return q

    def _place(self, actor, p: torch.Tensor, q) -> None:
        p = torch.as_tensor(p, dtype=torch.float32, device=self.device).reshape(-1, 3)
        q = torch.as_tensor(q, dtype=torch.float32, device=self.device).reshape(-1, 4).expand(p.shape[0], 4)
        actor.set_pose(Pose.create_from_pq(p=p, q=q))

    # -- the API the expert uses --------------------------------------------------------------------------
    @property
    def arms(self) -> list[Panda]:
        return list(self.agent.agents)

    def tcp_pose(self, arm: int, env_idx: int = 0) -> sapien.Pose:
        return sp(self.agent.agents[arm].tcp.pose, env_idx)

    def object_pose(self, name: str, env_idx: int = 0) -> sapien.Pose:
        return sp(self._obj(name).pose, env_idx)

    def grasp_names(self) -> list[str]:
        return list(self._grasp_frames())

    def grasp_arm(self, name: str) -> int:
        """The arm (index into panda-0..) that RoboFactory's expert uses for grasp `name`."""
        return self._grasp(name).arm

    def grasp_object(self, name: str) -> str:
        """The object (key of `self.objects`) that grasp `name` holds."""
        return self._grasp(name).obj

    def grasp_pose(self, name: str, env_idx: int = 0) -> sapien.Pose:
        """World TCP pose for grasp `name` on the object's current pose (see the task file for the list).

        The sign of the closing axis is chosen to agree with the grasping arm's current TCP y axis, so the wrist
        turns as little as possible (the grasp is symmetric under that flip).
        """
        g = self._grasp(name)
        obj = self.object_pose(g.obj, env_idx)
        tcp_y = self.tcp_pose(g.arm, env_idx).to_transformation_matrix()[:3, 1]
        if g.kind == "cube":
            R = obj.to_transformation_matrix()[:3, :3]
            cands = [R[:, 0], R[:, 1]]
            closing = max(cands, key=lambda a: abs(float(a[:2] @ tcp_y[:2])))
            return self._align(topdown_grasp(obj.p, closing), tcp_y)
        return self._align(obj * g.local, tcp_y)

    @staticmethod
    def _align(pose: sapien.Pose, tcp_y: np.ndarray) -> sapien.Pose:
        y = pose.to_transformation_matrix()[:3, 1]
        return pose * FLIP_Z if float(y @ tcp_y) < 0 else pose

    def target_names(self) -> list[str]:
        return list(self._target_poses(0))

    def target_pose(self, name: str, env_idx: int = 0) -> sapien.Pose:
        """Where object `name` should be brought (world pose of the object's frame; see the task file).

        To reach it with a held object: tcp_target = target_pose(name) * object_pose(name).inv() * tcp_pose(arm).
        Some targets are TCP poses instead (documented per task, e.g. TakePhoto's "press").
        """
        table = self._target_poses(env_idx)
        if name not in table:
            raise BadInputError(
                f"target_pose: unknown target {name!r} for {self.SPEC.id}; valid: {', '.join(table)}"
            )
        return table[name]

    def set_solved(self) -> None:
        """Move objects straight into a configuration that satisfies evaluate() (for tests; no arm holds them)."""
        self._solved_layout()
        if self.gpu_sim_enabled:
            self.scene._gpu_apply_all()
            self.scene.px.gpu_update_articulation_kinematics()
            self.scene._gpu_fetch_all()

    def _grasp(self, name: str) -> GraspFrame:
        frames = self._grasp_frames()
        if name not in frames:
            raise BadInputError(
                f"grasp_pose: unknown grasp {name!r} for {self.SPEC.id}; valid: {', '.join(frames)}"
            )
        return frames[name]

    def _obj(self, name: str):
        if name not in self.objects:
            raise BadInputError(
                f"unknown object {name!r} for {self.SPEC.id}; valid: {', '.join(self.objects)}"
            )
        return self.objects[name]

    def _grasp_frames(self) -> dict[str, GraspFrame]:
        raise NotImplementedError

    def _target_poses(self, env_idx: int) -> dict[str, sapien.Pose]:
        raise NotImplementedError

    def _solved_layout(self) -> None:
        raise NotImplementedError

    def _lifted(self, name: str, dz: float, env_idx: int) -> sapien.Pose:
        pose = self.object_pose(name, env_idx)
        return sapien.Pose(p=pose.p + np.array([0.0, 0.0, dz]), q=pose.q)

    def _raise_objects(self, heights: dict[str, float]) -> None:
        """Set each named object's z (its origin) to the given height, keeping xy and orientation."""
        for name, z in heights.items():
            actor = self._obj(name)
            p = actor.pose.p.clone()
            p[:, 2] = z
            self._place(actor, p, actor.pose.q)

    # -- rewards are not used: RoboFactory's dense reward is always 0; sparse is the success flag ----------
    def compute_sparse_reward(self, obs, action, info):
        return info["success"].to(torch.float32)

    def compute_dense_reward(self, obs, action, info):
        return torch.zeros(self.num_envs, device=self.device)

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info)

    def _get_obs_extra(self, info: dict):
        return dict()


CUBE_SIZE = 0.04


def is_stacked(top_p: torch.Tensor, bottom_p: torch.Tensor, half: float = CUBE_SIZE / 2) -> torch.Tensor:
    """RoboFactory's stack test for two cubes (b, 3): xy within |half_xy| + 5 mm, z gap of one cube +- 5 mm."""
    d = top_p - bottom_p
    xy_ok = torch.linalg.norm(d[:, :2], dim=1) <= float(np.hypot(half, half)) + 0.005
    z_ok = torch.abs(d[:, 2] - 2 * half) <= 0.005
    return xy_ok & z_ok
