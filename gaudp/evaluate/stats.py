"""Success-rate statistics: the Wilson score interval (good at 0 %, 100 % and small n, unlike p +- 1.96 se) and
the paired comparison of two cells on their shared seeds (exact McNemar)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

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


@dataclass(frozen=True)
class PairedOutcomes:
    """Two cells' outcomes on the seeds both ran: a paired comparison, which separates two policies that two
    overlapping Wilson intervals cannot (the seeds that both solve or both fail say nothing about the gap)."""

    seeds: int
    a: int  # successes of a on the shared seeds
    b: int
    only_a: int  # seeds a solves and b does not
    only_b: int

    @property
    def p_value(self) -> float:
        """Two-sided exact McNemar test: under no difference the discordant seeds split as fair coin flips."""
        return mcnemar_exact(self.only_a, self.only_b)


def paired_outcomes(a: dict[int, bool], b: dict[int, bool]) -> PairedOutcomes | None:
    """a and b: success per seed. None without a shared seed."""
    shared = sorted(set(a) & set(b))
    if not shared:
        return None
    return PairedOutcomes(
        seeds=len(shared),
        a=sum(a[s] for s in shared),
        b=sum(b[s] for s in shared),
        only_a=sum(a[s] and not b[s] for s in shared),
        only_b=sum(b[s] and not a[s] for s in shared),
    )


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """The exact (binomial) McNemar p-value, two-sided; 1.0 with no discordant pair."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(min(only_a, only_b), n, 0.5).pvalue)


def holm_adjusted(p_values: list[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p-values, in their own order: a table with many rows has
    some small p by chance, and an adjusted p below 0.05 keeps the chance of any false "real difference" in
    the whole family under 5 %. The k-th smallest of m becomes (m - k + 1) x p, at least the one before it,
    at most 1."""
    order = sorted(range(len(p_values)), key=lambda i: p_values[i])
    out = [1.0] * len(p_values)
    running = 0.0
    for k, i in enumerate(order):
        running = max(running, min(1.0, (len(p_values) - k) * p_values[i]))
        out[i] = running
    return out
