"""An evaluation step cap derived from the training demos, for tasks whose step limit dwarfs their demos.

A failed episode runs to the task's limit, so on CameraAlignment-rf and TakePhoto-rf (1,500 steps, demos of
100-250) failures cost most of an evaluation. A policy that has not succeeded after several times the
longest expert demo rarely succeeds later: in the committed evaluations that ran to the task's limit, the
latest success came at 3.76x the longest demo without perturbations and at 4.19x under random lighting.
`step_cap` k stops episodes at ceil(k x the longest training demo), where that is below the task's own
limit.

Capping only turns a success after the cap into a failure. So an uncapped evaluation gives exactly the
capped outcomes when every success in it came before the cap (`outcomes_kept`), which is how the cap is
checked against evaluations that ran to the task's limit.
"""

from __future__ import annotations

import math
from fractions import Fraction

from gaudp.errors import BadInputError


def check_step_cap(step_cap: float | None, field: str = "step_cap") -> float | None:
    """None or a multiple >= 1 of the longest demo (a cap below one demo would fail the expert itself)."""
    if step_cap is None:
        return None
    if not math.isfinite(step_cap) or step_cap < 1.0:
        raise BadInputError(f"expected a multiple of the longest demo >= 1, got {step_cap}", field=field)
    return float(step_cap)


def longest_demo(episodes: list[dict], where: str) -> int:
    """The most steps of any episode in an expert store's index (EpisodeStore.episodes; no arrays read)."""
    lengths = [int(e["length"]) for e in episodes]
    if not lengths:
        raise BadInputError(f"{where}: holds no episodes to derive a step cap from", field="train_data")
    return max(lengths)


def capped_limit(step_cap: float, longest: int, task_limit: int) -> int | None:
    """ceil(step_cap x longest) when it is below the task's limit, else None (the task's own limit)."""
    cap = math.ceil(Fraction(str(step_cap)) * longest)  # exact: 1.1 x 100 is 110, not 111
    return cap if cap < task_limit else None


def cap_for_store(step_cap: float, store, task: str) -> tuple[int | None, int]:
    """(the capped limit or None, the longest demo) for a policy trained on `store` (an EpisodeStore) of `task`."""
    from gaudp.sim import check_task

    longest = longest_demo(store.episodes, str(store.path))
    return capped_limit(step_cap, longest, check_task(task).max_episode_steps), longest


def outcomes_kept(episodes: list[dict], max_steps: int) -> bool:
    """Whether stopping these episodes at `max_steps` would leave every outcome as it is: every success came
    at a step index below the cap (an episode of max_steps steps runs steps 0 .. max_steps - 1). For the
    "step" success check, where an episode succeeds at its first successful step; "chunk" counts it later."""
    return all(int(e["first_success_step"]) < max_steps for e in episodes if e.get("success"))
