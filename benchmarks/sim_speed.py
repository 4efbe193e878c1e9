"""Env steps per second with every task camera rendering: our `fast` profile vs stock ManiSkill, same run.

Ours: TwoRobotsStackCube-rf, fast profile (low-poly Panda, primitive table, `minimal` shader), 3 cameras;
one step = env.step + get_observation (RGB + depth of all cameras).
Stock: ManiSkill's TwoRobotStackCube-v1 with robot_uids ("panda", "panda") (stock Panda visual meshes, its
table-mesh scene), obs_mode "rgb+depth", its camera replaced by the same 3 camera poses, same resolution and
shader; one step = env.step (which renders). Both run 100 Hz physics / 20 Hz control.

    .venv/bin/python benchmarks/sim_speed.py [--steps 20 --blocks 5 --width 128 --height 96]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from mani_skill.envs.tasks.tabletop.two_robot_stack_cube import TwoRobotStackCube
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils.registration import register_env

import gaudp.sim as S
from gaudp.sim.base import camera_pose

TASK = "TwoRobotsStackCube-rf"


def _stock_env(width: int, height: int):
    cams = S.TASKS[TASK].cameras

    @register_env("GaudpBenchStockTwoRobotStackCube-v1", max_episode_steps=10_000, override=True)
    class StockThreeCams(TwoRobotStackCube):
        @property
        def _default_sensor_configs(self):
            return [CameraConfig(c.uid, camera_pose(c), width, height, c.fovy, c.near, c.far) for c in cams]

    return gym.make(
        "GaudpBenchStockTwoRobotStackCube-v1",
        robot_uids=("panda", "panda"),
        obs_mode="rgb+depth",
        control_mode="pd_joint_pos",
        render_backend="cpu",
        sim_backend="physx_cpu",
        num_envs=1,
    )


def _actions(env, n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    home = np.array(S.TASKS[TASK].arms[0].qpos[:7])
    keys = list(env.action_space.keys())
    return [{k: np.r_[home + rng.normal(0, 0.05, 7), 1.0].astype(np.float32) for k in keys} for _ in range(n)]


def _time_blocks(step_fn, actions, blocks: int) -> list[float]:
    for a in actions[:3]:  # warm up (first render compiles shaders)
        step_fn(a)
    per_step = []
    for _ in range(blocks):
        t = time.perf_counter()
        for a in actions:
            step_fn(a)
        per_step.append((time.perf_counter() - t) / len(actions))
    return per_step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20, help="steps per timed block")
    ap.add_argument("--blocks", type=int, default=5, help="timed blocks (the median is reported)")
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    ours = S.make_env(TASK, profile="fast", render=True, seed=args.seed, width=args.width, height=args.height)

    def ours_step(a):
        ours.step(a)
        S.get_observation(ours)

    t_ours = _time_blocks(ours_step, _actions(ours, args.steps, args.seed), args.blocks)
    ours.close()

    stock = _stock_env(args.width, args.height)
    stock.reset(seed=args.seed)
    t_stock = _time_blocks(stock.step, _actions(stock, args.steps, args.seed), args.blocks)
    stock.close()

    m_ours, m_stock = float(np.median(t_ours)), float(np.median(t_stock))
    print(f"cameras: 3 x {args.width}x{args.height}, 2 arms, {args.blocks} blocks x {args.steps} steps")
    print(
        f"ours  (fast profile, {TASK}):           {1 / m_ours:7.1f} steps/s  (median {1e3 * m_ours:.1f} ms/step)"
    )
    print(
        f"stock (TwoRobotStackCube-v1, 2x panda):        {1 / m_stock:7.1f} steps/s  (median {1e3 * m_stock:.1f} ms/step)"
    )
    print(f"ratio ours/stock: {m_stock / m_ours:.1f}x")


if __name__ == "__main__":
    main()
