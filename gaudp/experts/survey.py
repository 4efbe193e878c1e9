"""Expert success over a seed range, without rendering: the table in the README and closing note."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from gaudp.experts.collect import run_expert


@dataclass
class SurveyRow:
    task: str
    seeds: list[int]
    successes: int = 0
    lengths: list[int] = field(default_factory=list)  # successful episodes only
    failures: dict[int, str] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def rate(self) -> float:
        return self.successes / max(len(self.seeds), 1)

    @property
    def mean_length(self) -> float:
        return float(np.mean(self.lengths)) if self.lengths else float("nan")


def survey(task: str, seeds, profile: str = "fast") -> SurveyRow:
    """Run the expert on every seed in a renderer-free env; count task-predicate successes."""
    from gaudp.sim import make_env

    env = make_env(task, profile, render=False)
    row = SurveyRow(task, [int(s) for s in seeds])
    t0 = time.perf_counter()
    for s in row.seeds:
        run = run_expert(env, s, save_states=False)
        if run.success:
            row.successes += 1
            row.lengths.append(run.length)
        else:
            row.failures[s] = run.reason
    row.seconds = time.perf_counter() - t0
    env.close()
    return row
