"""Lockstep execution of per-arm plans as `pd_joint_pos` dict actions, RoboFactory style.

Stages are barriers: every arm of a stage is planned from its measured qpos, the stage lasts as long
as its longest plan, and an arm that finishes early repeats its last target. Arms outside the stage
hold their *last commanded* targets (RoboFactory re-commands the measured qpos, which lets a loaded
arm sag, fixed deliberately). Grippers ramp 0.1 per step for 20 steps.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping

import numpy as np
import sapien

from gaudp.experts.planner import ARM_DOF, MultiArmPlanner

GRIPPER_OPEN, GRIPPER_CLOSED = 1.0, -1.0
GRIPPER_STEPS = 20


class PlanFailed(RuntimeError):
    """A screw plan did not converge; the episode is a planning failure."""


class LockstepExecutor:
    """Drives all arms of `env` (a ManiSkill multi-agent env, one sub-scene) in lockstep.

    `on_step(action_dict)` is called before every env.step (the observation the action is taken from
    is still current), which is where collection records frames. `max_steps` guards the episode limit.
    """

    def __init__(
        self,
        env,
        planner: MultiArmPlanner,
        on_step: Callable[[dict], None] | None = None,
        max_steps: int | None = None,
    ):
        self.env = env
        self.planner = planner
        # the env's own keys, in agent order ("panda-i"; "panda_lowpoly-i" with the low-poly robot)
        self.uids = (
            list(env.unwrapped.agent.agents_dict)
            if hasattr(env.unwrapped.agent, "agents_dict")
            else [f"panda-{i}" for i in range(len(planner))]
        )
        self.targets = np.stack([k.qpos()[:ARM_DOF] for k in planner.arms]).astype(np.float64)  # (A, 7)
        self.grip = np.full(len(planner), GRIPPER_OPEN)
        self.on_step = on_step
        self.max_steps = max_steps
        self.steps = 0
        self.step_time_s = 0.0
        self.last_info: dict = {}

    def action(self) -> dict[str, np.ndarray]:
        return {
            u: np.concatenate([self.targets[i], [self.grip[i]]]).astype(np.float32)
            for i, u in enumerate(self.uids)
        }

    def _step(self) -> None:
        if self.max_steps is not None and self.steps >= self.max_steps:
            raise PlanFailed(f"episode step limit {self.max_steps} reached")
        act = self.action()
        if self.on_step is not None:
            self.on_step(act)
        t0 = time.perf_counter()
        _, _, _, _, info = self.env.step(act)
        self.step_time_s += time.perf_counter() - t0
        self.last_info = info
        self.steps += 1

    def move(self, poses: Mapping[int, sapien.Pose]) -> int:
        """Screw every listed arm to its TCP pose (world) together; returns the stage length."""
        plans = {}
        for arm, pose in poses.items():
            plan = self.planner.plan_screw(arm, pose)
            if plan is None:
                raise PlanFailed(f"screw plan for arm {arm} did not converge")
            plans[arm] = plan
        n = max((len(p) for p in plans.values()), default=0)
        for k in range(n):
            for arm, plan in plans.items():
                self.targets[arm] = plan[min(k, len(plan) - 1)]
            self._step()
        return n

    def gripper(
        self, arms: list[int], close: bool, steps: int = GRIPPER_STEPS, goal: float | None = None
    ) -> None:
        """Ramp the listed grippers toward closed (-1) or open (+1), 0.1 per step, for `steps` steps.

        `goal` stops the ramp at another command (a partial close: the finger target then sits just inside
        the object, so the squeeze is a few newtons instead of the full drive force).
        """
        if goal is None:
            goal = GRIPPER_CLOSED if close else GRIPPER_OPEN
        for _ in range(steps):
            for a in arms:
                self.grip[a] = round(
                    float(np.clip(self.grip[a] + np.sign(goal - self.grip[a]) * 0.1, -1, 1)), 6
                )
                if abs(self.grip[a] - goal) < 1e-6:
                    self.grip[a] = goal
            self._step()

    def hold(self, steps: int) -> None:
        for _ in range(steps):
            self._step()

    def tcp(self, arm: int) -> sapien.Pose:
        """Measured TCP pose (world)."""
        return self.planner.tcp_pose(arm)

    def commanded_tcp(self, arm: int) -> sapien.Pose:
        """TCP pose of the last commanded targets (the pose the arm is settling at)."""
        kin = self.planner.arms[arm]
        q = kin.qpos().copy()
        q[:ARM_DOF] = self.targets[arm]
        return kin.tcp_pose(q)
