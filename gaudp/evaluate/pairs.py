"""Which cell an evaluated cell is read against seed by seed: one rule for RESULTS.md's paired table and the
web app's cell view, so the two never name different references for the same cell.

A cell is paired with its task's GauDP cell (a GauDP cell with DP's): the paper's comparison. Of several
candidates, the reference is one under the same protocol and perturbations (another sampler or another
lighting is another experiment), then, in order: one with its episodes logged (without them there is no
seed to pair), one from the cell's own plan (same machine, same sitting), one with the same episode limit
(a step cap could cut a slow success), the most episodes; a tie goes to the first folder in path order.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TypeVar

from gaudp.evaluate.episode_log import has_episode_log
from gaudp.evaluate.result_files import protocol_of
from gaudp.sim import TASKS
from gaudp.variants import variant_name

# the variant a cell's variant is read against; every other variant is read against GauDP
REFERENCE_VARIANT = {"gaudp": "dp"}
DEFAULT_REFERENCE = "gaudp"

T = TypeVar("T")


def variant_of(result: dict) -> str:
    """'gaudp', 'dp/large': the variant name of an evaluation's policy kind and ablation."""
    return variant_name(str(result.get("policy_kind")), str(result.get("ablation", "none")))


def reference_variant(result: dict) -> str:
    return REFERENCE_VARIANT.get(variant_of(result), DEFAULT_REFERENCE)


def episode_limit(result: dict) -> int | None:
    """The step limit a cell's episodes ran under: its cap, else its task's own limit (an uncapped cell stores
    max_steps None, the same limit as a cap equal to the task's)."""
    if result.get("max_steps"):
        return int(result["max_steps"])
    spec = TASKS.get(str(result.get("task")))
    return None if spec is None else spec.max_episode_steps


def plan_of(result: dict, folder: Path | None) -> str | None:
    """The plan a cell belongs to: the one its results.json names, else the folder it lies in
    (results/<plan>/<task>/<method>), as a hand-run evaluation's names none."""
    named = (result.get("plan") or {}).get("name")
    return named or (Path(folder).parent.parent.name if folder is not None else None)


def paired_reference(
    result: dict,
    candidates: Iterable[T],
    entry: Callable[[T], tuple[dict, Path | None]],
    where: Path | None = None,
    variant: str | None = None,
) -> T | None:
    """The candidate the cell `result` (in folder `where`) is read against (module docstring), None where
    there is none. A candidate is whatever the caller holds (a result dict, a cell); `entry` gives its result
    and its folder. `variant` reads it against another variant's cell by the same rule ('dp': DP's)."""
    want, proto = variant or reference_variant(result), protocol_of(result)
    perturbed = sorted(result.get("robustness") or [])
    plan, limit = plan_of(result, where), episode_limit(result)
    eligible = []
    for c in candidates:
        r, folder = entry(c)
        if (
            r is not result
            and r.get("task") == result.get("task")
            and variant_of(r) == want
            and protocol_of(r) == proto
            and sorted(r.get("robustness") or []) == perturbed
        ):
            rank = (
                has_episode_log(folder),
                plan is not None and plan_of(r, folder) == plan,
                episode_limit(r) == limit,
                r["episodes"],
            )
            eligible.append((rank, str(folder or ""), c))
    if not eligible:
        return None
    best = max(rank for rank, _, _ in eligible)
    return min((item for item in eligible if item[0] == best), key=lambda item: item[1])[2]
