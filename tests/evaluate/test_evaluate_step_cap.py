"""The data-derived step cap: the rule, and the check that an uncapped evaluation keeps its outcomes under it."""

from __future__ import annotations

import pytest

from gaudp.errors import BadInputError
from gaudp.evaluate.step_cap import capped_limit, check_step_cap, longest_demo, outcomes_kept


def test_the_cap_is_a_multiple_of_the_longest_demo_below_the_task_limit():
    assert capped_limit(4, 129, 1500) == 516  # CameraAlignment-rf: demos of at most 129 steps
    assert capped_limit(4, 243, 1500) == 972  # TakePhoto-rf
    assert capped_limit(2.5, 101, 1500) == 253  # rounded up: never below k demos
    assert capped_limit(1.1, 100, 1500) == 110  # exact decimal arithmetic (1.1 * 100 is 110.00000000000001)
    assert capped_limit(4, 572, 800) is None  # ThreeRobotsStackCube-rf keeps its own limit
    assert capped_limit(4, 125, 500) is None  # exactly the limit: the limit stands


def test_longest_demo_reads_the_store_index():
    assert longest_demo([{"length": 101}, {"length": 129}, {"length": 110}], "s") == 129
    with pytest.raises(BadInputError, match="s: holds no episodes"):
        longest_demo([], "s")


@pytest.mark.parametrize("bad", [0, 0.99, -1, float("nan"), float("inf")])
def test_bad_caps_are_refused(bad):
    with pytest.raises(BadInputError, match="step_cap"):
        check_step_cap(bad)


def test_outcomes_kept_only_when_every_success_came_before_the_cap():
    eps = [
        {"success": True, "first_success_step": 414},
        {"success": False, "first_success_step": None},
        {"success": True, "first_success_step": 60},
    ]
    assert outcomes_kept(eps, 440)  # LiftBarrier-rf GauDP's latest success under a 4x cap of 110 steps
    assert outcomes_kept(eps, 415)  # step 414 is the 415th step: inside an episode of 415 steps
    assert not outcomes_kept(eps, 414)
