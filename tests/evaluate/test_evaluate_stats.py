"""Wilson interval against textbook values and scipy's independent implementation; summary arithmetic."""

from __future__ import annotations

import pytest
from scipy.stats import binomtest

from gaudp.errors import BadInputError
from gaudp.evaluate.stats import summarize_episodes, wilson_interval


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (0, 10, 0.0, 0.2775),  # Newcombe (1998) / Agresti & Coull (1998) tables
        (5, 10, 0.2366, 0.7634),
        (10, 10, 0.7225, 1.0),
        (72, 100, 0.6251, 0.7986),
    ],
)
def test_wilson_known_values(k: int, n: int, lo: float, hi: float) -> None:
    a, b = wilson_interval(k, n)
    assert a == pytest.approx(lo, abs=1e-4) and b == pytest.approx(hi, abs=1e-4)


@pytest.mark.parametrize(("k", "n"), [(1, 100), (9, 100), (31, 100), (50, 50), (3, 7)])
def test_wilson_matches_scipy(k: int, n: int) -> None:
    ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9)


def test_wilson_bad_input() -> None:
    for k, n in ((1, 0), (-1, 5), (6, 5)):
        with pytest.raises(BadInputError):
            wilson_interval(k, n)


def test_summary_numbers() -> None:
    rows = [
        {"seed": 1, "success": True, "steps": 10, "policy_calls": 2, "policy_time_s": 1.0},
        {"seed": 2, "success": False, "steps": 50, "policy_calls": 8, "policy_time_s": 4.0},
        {"seed": 3, "success": True, "steps": 30, "policy_calls": 5, "policy_time_s": 2.0},
    ]
    s = summarize_episodes(rows)
    assert s["successes"] == 2 and s["success_rate"] == pytest.approx(2 / 3)
    assert s["mean_steps_to_success"] == pytest.approx(20.0)
    assert s["policy_calls_per_s"] == pytest.approx(15 / 7.0)
    assert s["wilson95"] == pytest.approx([0.2077, 0.9385], abs=1e-4)  # Wilson's 95 % for 2 of 3, by hand


@pytest.mark.parametrize("n", [1, 7, 100])
def test_wilson_edges_are_exact(n: int) -> None:
    """No successes: the interval starts at exactly 0; all successes: it ends at exactly 1 (a plot's error bar
    below a 0 % bar must not be negative)."""
    assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0
