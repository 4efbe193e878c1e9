"""MultiArmPlanner + LockstepExecutor on a real task env (no renderer): accuracy, lockstep, holding, gripper ramp."""

from __future__ import annotations

import numpy as np
import pytest
import sapien

from gaudp.experts.executor import LockstepExecutor
from gaudp.experts.planner import ArmKinematics, MultiArmPlanner, time_parameterize


@pytest.fixture(scope="module")
def env():
    from gaudp.sim import make_env

    e = make_env("TwoRobotsStackCube-rf", "fast", render=False, seed=0)
    yield e
    e.close()


def test_fk_matches_simulator_and_jacobian_is_tcp_point_velocity(env) -> None:
    u = env.unwrapped
    kin = ArmKinematics(u.agent.agents[1])
    q = kin.qpos()
    assert np.allclose(kin.tcp_pose(q).p, u.tcp_pose(1).p, atol=1e-4)
    dq = np.zeros_like(q)
    dq[:7] = np.random.default_rng(0).normal(size=7) * 1e-3
    dp = np.asarray(kin.tcp_pose_root(q + dq).p, np.float64) - np.asarray(kin.tcp_pose_root(q).p, np.float64)
    assert np.allclose(kin.jacobian_root(q)[:3] @ dq[:7], dp, atol=2e-5)


def test_screw_move_reaches_target_in_lockstep_and_idle_arm_holds(env) -> None:
    env.reset(seed=0)
    u = env.unwrapped
    actions = []
    planner = MultiArmPlanner(u.agent.agents)
    ex = LockstepExecutor(env, planner, on_step=lambda a: actions.append({k: v.copy() for k, v in a.items()}))
    start1 = ex.targets[1].copy()
    tcp0 = ex.tcp(0)
    target = sapien.Pose(p=np.asarray(tcp0.p) + np.array([0.05, 0.0, -0.10]), q=tcp0.q)
    n = ex.move({0: target})
    assert 15 <= n <= 45  # RoboFactory: 24-28 steps for such moves; TOPP-RA at 0.9 rad/s, 0.9 rad/s^2
    ex.hold(10)
    assert np.linalg.norm(ex.tcp(0).p - target.p) < 3e-3
    k1 = ex.uids[1]
    assert all(
        np.array_equal(a[k1][:7], start1.astype(np.float32)) for a in actions
    )  # idle arm holds its command
    # consecutive joint targets respect the velocity limit (0.9 rad/s at dt 0.05 -> <= 0.045 rad per step + slack)
    q0 = np.stack([a[ex.uids[0]][:7] for a in actions[:n]])
    assert np.abs(np.diff(q0, axis=0)).max() < 0.05
    # both arms together: one stage, as long as the longer plan
    tcp1 = ex.tcp(1)
    t1 = sapien.Pose(p=np.asarray(tcp1.p) + np.array([0.0, 0.0, 0.08]), q=tcp1.q)
    t0 = sapien.Pose(p=np.asarray(ex.tcp(0).p) + np.array([0.0, 0.0, 0.02]), q=ex.tcp(0).q)
    steps_before = ex.steps
    n2 = ex.move({0: t0, 1: t1})
    assert ex.steps - steps_before == n2
    ex.hold(10)
    assert np.linalg.norm(ex.tcp(1).p - t1.p) < 3e-3 and np.linalg.norm(ex.tcp(0).p - t0.p) < 3e-3


def test_gripper_ramps_by_tenths_over_twenty_steps(env) -> None:
    env.reset(seed=0)
    u = env.unwrapped
    grips = []
    ex = LockstepExecutor(
        env, MultiArmPlanner(u.agent.agents), on_step=lambda a: grips.append(a[ex.uids[0]][7])
    )
    ex.gripper([0], close=True)
    assert len(grips) == 20
    assert np.allclose(grips, np.round(np.arange(0.9, -1.05, -0.1), 6), atol=1e-6)
    assert ex.grip[1] == 1.0
    ex.gripper([0], close=False, steps=5)
    assert np.allclose(grips[-5:], [-0.9, -0.8, -0.7, -0.6, -0.5], atol=1e-6)


def test_time_parameterize_limits_and_endpoint() -> None:
    path = np.linspace(np.zeros(7), np.full(7, 0.6), 8)
    traj = time_parameterize(path)
    assert np.allclose(traj[-1], path[-1])
    assert np.abs(np.diff(traj, axis=0)).max() <= 0.9 * 0.05 + 1e-3
    # rest-to-rest 0.6 rad at 0.9 rad/s^2 never reaches 0.9 rad/s: t = 2 sqrt(0.6 / 0.9) = 1.63 s -> ~33 steps
    assert 28 <= len(traj) <= 40
