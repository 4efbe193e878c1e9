"""Success-rate statistics: the Wilson score interval (good at 0 %, 100 % and small n, unlike p +- 1.96 se)."""

from __future__ import annotations

import math
from collections.abc import Iterable

from gaudp.errors import BadInputError

Z95 = 1.959963984540054  # two-sided 95 % normal quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """(low, high) of the Wilson score interval for `successes` out of `n` trials."""
    if n <= 0 or not 0 <= successes <= n:
        raise BadInputError(f"wilson_interval: need 0 <= successes <= n and n > 0, got {successes}/{n}")
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # exact at the edges (the formula gives them up to a rounding error): no successes -> 0, all -> 1
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def summarize_episodes(rows: Iterable[dict]) -> dict:
    """Episode result rows (eval JSONL lines) -> success rate, Wilson 95 %, mean steps to success, calls/s."""
    rows = list(rows)
    n = len(rows)
    if n == 0:
        raise BadInputError("summarize_episodes: no episode results")
    k = sum(bool(r["success"]) for r in rows)
    lo, hi = wilson_interval(k, n)
    steps = [int(r["steps"]) for r in rows if r["success"]]
    calls = sum(int(r.get("policy_calls", 0)) for r in rows)
    busy = sum(float(r.get("policy_time_s", 0.0)) for r in rows)
    return {
        "episodes": n,
        "successes": k,
        "success_rate": k / n,
        "wilson95": [lo, hi],
        "mean_steps_to_success": (sum(steps) / len(steps)) if steps else None,
        "mean_steps": sum(int(r["steps"]) for r in rows) / n,
        "policy_calls": calls,
        "policy_calls_per_s": (calls / busy) if busy > 0 else None,
        "mean_policy_latency_s": (busy / calls) if calls else None,
        "mean_episode_wall_s": sum(float(r.get("wall_s", 0.0)) for r in rows) / n,
    }
