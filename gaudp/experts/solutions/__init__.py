"""One expert solution per task, RoboFactory's strategy, in a file named as the task's own.

A solution is `solve(env, ex)`: `env` is the unwrapped task env (its grasp/target API), `ex` a
LockstepExecutor bound to it. It raises PlanFailed when a screw plan does not converge; success is
decided afterwards by the task's own evaluate().
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from gaudp.errors import BadInputError


def solution_for(task: str) -> Callable:
    """The solution in the file named as the task's own (gaudp.sim.TASK_FILES)."""
    from gaudp.sim import TASK_FILES

    if task not in TASK_FILES:
        raise BadInputError(f"no expert solution for {task!r}; valid: {', '.join(TASK_FILES)}", field="task")
    return importlib.import_module(f"gaudp.experts.solutions.{TASK_FILES[task]}").solve


def tasks_with_solutions() -> list[str]:
    from gaudp.sim import TASK_FILES

    return list(TASK_FILES)
