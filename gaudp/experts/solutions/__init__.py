"""One expert solution per task, RoboFactory's strategy (notes/robofactory.md sections 1-7).

A solution is `solve(env, ex)`: `env` is the unwrapped task env (its grasp/target API), `ex` a
LockstepExecutor bound to it. It raises PlanFailed when a screw plan does not converge; success is
decided afterwards by the task's own evaluate().
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from gaudp.errors import BadInputError

_MODULES = {
    "LiftBarrier-rf": "lift_barrier",
    "PlaceFood-rf": "place_food",
    "TwoRobotsStackCube-rf": "two_robots_stack_cube",
    "CameraAlignment-rf": "camera_alignment",
    "ThreeRobotsStackCube-rf": "three_robots_stack_cube",
    "TakePhoto-rf": "take_photo",
}

# RoboFactory's expert episode lengths (notes section 0): measured means where known, else estimates.
ROBOFACTORY_LENGTH = {
    "LiftBarrier-rf": "~100 (est.)",
    "PlaceFood-rf": "~200-230 (est.)",
    "TwoRobotsStackCube-rf": "257 (237-272, measured)",
    "CameraAlignment-rf": "~85-110 (est.)",
    "ThreeRobotsStackCube-rf": "450 (445-456, measured)",
    "TakePhoto-rf": "~170-210 (est.)",
}


def solution_for(task: str) -> Callable:
    if task not in _MODULES:
        raise BadInputError(f"TASK: no expert solution for {task!r}; valid: {', '.join(_MODULES)}")
    return importlib.import_module(f"gaudp.experts.solutions.{_MODULES[task]}").solve


def tasks_with_solutions() -> list[str]:
    return list(_MODULES)
