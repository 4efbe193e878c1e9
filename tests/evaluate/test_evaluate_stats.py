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


@pytest.mark.parametrize(
    ("only_a", "only_b", "p"),
    [
        (4, 0, 0.125),  # 2 x (1/2)^4
        (10, 1, 24 / 2048),  # 2 x (C(11,0) + C(11,1)) / 2^11
        (3, 4, 1.0),  # the nearest split to even: no evidence
        (0, 0, 1.0),  # no discordant seed
        (0, 19, 2 / 2**19),
    ],
)
def test_exact_mcnemar_by_hand(only_a: int, only_b: int, p: float) -> None:
    from gaudp.evaluate.stats import mcnemar_exact

    assert mcnemar_exact(only_a, only_b) == pytest.approx(p, rel=1e-12)


def test_paired_outcomes_count_the_shared_seeds_only() -> None:
    from gaudp.evaluate.stats import paired_outcomes

    a = {1000: True, 1001: True, 1002: False, 1003: True, 1099: True}  # 1099: a's alone
    b = {1000: True, 1001: False, 1002: True, 1003: False, 1050: False}
    pair = paired_outcomes(a, b)
    assert (pair.seeds, pair.a, pair.b, pair.only_a, pair.only_b) == (4, 3, 2, 2, 1)
    assert pair.p_value == pytest.approx(1.0)
    assert paired_outcomes({1: True}, {2: True}) is None


def test_holm_adjusts_each_p_for_the_whole_family_in_its_own_order():
    from gaudp.evaluate.stats import holm_adjusted

    # m = 4, sorted 0.01, 0.02, 0.03, 0.5: 4 x 0.01 = 0.04, 3 x 0.02 = 0.06, 2 x 0.03 = 0.06, 1 x 0.5 = 0.5
    assert holm_adjusted([0.03, 0.5, 0.01, 0.02]) == pytest.approx([0.06, 0.5, 0.04, 0.06])
    # a step-down never falls below the step before it, and never passes 1
    assert holm_adjusted([0.04, 0.045]) == pytest.approx([0.08, 0.08])
    assert holm_adjusted([0.6, 0.7]) == [1.0, 1.0]
    assert holm_adjusted([]) == []
