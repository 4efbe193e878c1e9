"""RoboFactory's screw-motion planner, rebuilt on SAPIEN's Pinocchio model and TOPP-RA (no mplib).

Why not mplib: every mplib release needs numpy < 2 and segfaults under numpy 2, which rerun-sdk
needs. RoboFactory's experts only ever use mplib's *screw*
motion without collision or joint-limit checks, which is: pseudo-inverse Jacobian steps (at most
0.1 rad; damped least squares here) along the twist from the current TCP pose to the target, then TOPP-RA with 0.9 rad/s and
0.9 rad/s^2 sampled at the control timestep; every sample is one `pd_joint_pos` env step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import sapien
from scipy.spatial.transform import Rotation

TCP_LINK = "panda_hand_tcp"
ARM_DOF = 7


@dataclass
class ScrewConfig:
    """Settings of RoboFactory's `plan_screw` + TOPP (motionplanner.py / mplib 0.1.1 defaults)."""

    qpos_step: float = 0.1  # rad, largest joint change per IK step
    pos_tol: float = 1e-3  # m
    rot_tol: float = 1e-3  # rad
    max_iters: int = 400
    damping: float = 0.02  # damped-least-squares lambda (m / rad)
    vel_limit: float = 0.9  # rad/s on all 7 joints
    acc_limit: float = 0.9  # rad/s^2
    dt: float = 0.05  # control timestep (20 Hz)


class ArmKinematics:
    """Forward kinematics and Jacobian of one Panda, in the world frame, from SAPIEN's Pinocchio model.

    `agent` is a ManiSkill agent on the CPU backend (one sub-scene); the base is static, so the
    root pose is read once.
    """

    def __init__(self, agent):
        art = agent.robot._objs[0]
        self.model = art.create_pinocchio_model()
        names = [link.name for link in art.get_links()]
        matches = [i for i, n in enumerate(names) if n.endswith(TCP_LINK)]
        if len(matches) != 1:
            raise RuntimeError(f"ArmKinematics: expected one link ending in {TCP_LINK!r}, found {matches}")
        self.tcp = matches[0]
        self.dof = len(art.get_qpos())
        self.root = art.get_root_pose()
        self.root_inv = self.root.inv()
        self._art = art

    def qpos(self) -> np.ndarray:
        """Measured joint positions (dof,) of the live articulation."""
        return np.asarray(self._art.get_qpos(), dtype=np.float64)

    def tcp_pose_root(self, q: np.ndarray) -> sapien.Pose:
        self.model.compute_forward_kinematics(np.asarray(q, dtype=np.float64))
        return self.model.get_link_pose(self.tcp)

    def tcp_pose(self, q: np.ndarray) -> sapien.Pose:
        return self.root * self.tcp_pose_root(q)

    def jacobian_root(self, q: np.ndarray) -> np.ndarray:
        """(6, 7) rows [TCP point velocity; angular velocity] in the root frame, arm joints only.

        SAPIEN's `get_link_jacobian(local=False)` is Pinocchio's spatial (WORLD) Jacobian, whose linear rows
        are the velocity of the point at the root origin (checked by finite differences); shifting it to
        the TCP point (v_tcp = v_o - p x w) makes the twist a plain (dp, axis*angle) and the path a straight
        TCP line.
        """
        q = np.asarray(q, dtype=np.float64)
        self.model.compute_full_jacobian(q)
        J = np.asarray(self.model.get_link_jacobian(self.tcp, local=False), dtype=np.float64)[:, :ARM_DOF]
        p = np.asarray(self.tcp_pose_root(q).p, dtype=np.float64)
        lin = J[:3] - np.cross(p, J[3:].T).T
        return np.concatenate([lin, J[3:]], 0)


def _twist(target: sapien.Pose, cur: sapien.Pose) -> np.ndarray:
    """(dp, axis*angle of target * cur^-1), both poses in the same frame."""
    dp = np.asarray(target.p, dtype=np.float64) - np.asarray(cur.p, dtype=np.float64)
    qt = Rotation.from_quat(np.roll(np.asarray(target.q, dtype=np.float64), -1))  # wxyz -> xyzw
    qc = Rotation.from_quat(np.roll(np.asarray(cur.q, dtype=np.float64), -1))
    return np.concatenate([dp, (qt * qc.inv()).as_rotvec()])


def screw_path(
    kin: ArmKinematics, q_start: np.ndarray, target_world: sapien.Pose, cfg: ScrewConfig = ScrewConfig()
) -> np.ndarray | None:
    """Joint waypoints (N, 7) from q_start's arm joints to the target TCP pose; None if IK does not converge."""
    q = np.asarray(q_start, dtype=np.float64).copy()
    target = kin.root_inv * target_world
    path = [q[:ARM_DOF].copy()]
    for _ in range(cfg.max_iters):
        tw = _twist(target, kin.tcp_pose_root(q))
        if np.linalg.norm(tw[:3]) < cfg.pos_tol and np.linalg.norm(tw[3:]) < cfg.rot_tol:
            return np.asarray(path)
        J = kin.jacobian_root(q)
        # damped least squares: a plain pseudo-inverse oscillates forever near the stretched-arm
        # singularity that far reaches (3-arm tasks) run into; the damping barely changes regular steps
        dq = J.T @ np.linalg.solve(J @ J.T + cfg.damping**2 * np.eye(6), tw)
        m = np.abs(dq).max()
        if m > cfg.qpos_step:
            dq *= cfg.qpos_step / m
        q[:ARM_DOF] += dq
        path.append(q[:ARM_DOF].copy())
    return None


def time_parameterize(path: np.ndarray, cfg: ScrewConfig = ScrewConfig()) -> np.ndarray:
    """TOPP-RA over waypoints (N, 7) -> joint targets (M, 7) sampled every cfg.dt (mplib's TOPP)."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    path = np.asarray(path, dtype=np.float64)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])
    path = path[keep]
    if len(path) < 2:
        return path[-1:].copy()
    ss = np.linspace(0.0, 1.0, len(path))
    spline = ta.SplineInterpolator(ss, path)
    v = np.full(path.shape[1], cfg.vel_limit)
    a = np.full(path.shape[1], cfg.acc_limit)
    pc_vel = constraint.JointVelocityConstraint(np.stack([-v, v], 1))
    pc_acc = constraint.JointAccelerationConstraint(np.stack([-a, a], 1))
    inst = algo.TOPPRA([pc_vel, pc_acc], spline, parametrizer="ParametrizeConstAccel")
    traj = inst.compute_trajectory()
    if (
        traj is None
    ):  # TOPP failed: fall back to the raw waypoints, one per step (RoboFactory: one direct step)
        return path[1:].copy()
    n = max(int(traj.duration / cfg.dt), 1)
    ts = np.linspace(0.0, traj.duration, n)
    out = np.asarray(traj(ts))
    out[-1] = path[-1]
    return out


class MultiArmPlanner:
    """One screw planner per arm. Arms are indexed 0..A-1 in the env's agent order."""

    def __init__(self, agents, cfg: ScrewConfig | None = None):
        self.cfg = cfg or ScrewConfig()
        self.arms = [ArmKinematics(a) for a in agents]
        self.plan_time_s = 0.0

    def __len__(self) -> int:
        return len(self.arms)

    def tcp_pose(self, arm: int, q: np.ndarray | None = None) -> sapien.Pose:
        kin = self.arms[arm]
        return kin.tcp_pose(kin.qpos() if q is None else q)

    def plan_screw(
        self, arm: int, target: sapien.Pose, q_start: np.ndarray | None = None
    ) -> np.ndarray | None:
        """Joint targets (M, 7), one per env step, ending at the target TCP pose; None if IK fails."""
        t0 = time.perf_counter()
        kin = self.arms[arm]
        q = kin.qpos() if q_start is None else np.asarray(q_start, dtype=np.float64)
        if len(q) == ARM_DOF:
            q = np.concatenate([q, kin.qpos()[ARM_DOF:]])
        path = screw_path(kin, q, target, self.cfg)
        out = None if path is None else time_parameterize(path, self.cfg)
        self.plan_time_s += time.perf_counter() - t0
        return out
