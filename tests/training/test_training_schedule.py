"""The shared LR schedule: factors at known steps, worked out by hand from the warm-up + cosine definition."""

from __future__ import annotations

import math

import pytest
import torch

from gaudp.training import warmup_cosine

R2 = math.sqrt(2) / 2  # cos(pi / 4)


def test_policy_schedule_ramps_to_full_lr_on_the_last_warmup_step_then_decays_to_zero():
    # warm-up 4, 12 steps: the ramp is (step + 1) / 4; the cosine runs over steps 4..12 (8 steps)
    f = warmup_cosine(4, 12)
    expected = {
        0: 0.25,
        1: 0.5,
        2: 0.75,
        3: 1.0,  # ramp
        4: 1.0,  # cosine at progress 0
        6: 0.5 * (1 + R2),  # progress 2/8 = 1/4: (1 + cos(pi/4)) / 2
        8: 0.5,  # progress 1/2
        10: 0.5 * (1 - R2),  # progress 3/4
        12: 0.0,  # progress 1
        20: 0.0,  # past the end: stays at the floor
    }
    for step, want in expected.items():
        assert f(step) == pytest.approx(want, abs=1e-12), step


def test_recon_schedule_ramps_over_one_more_step_and_decays_to_its_floor():
    # the reconstructor loops: ramp (step + 1) / (4 + 1), floor 0.1: 0.1 + 0.9 * (1 + cos(pi p)) / 2
    f = warmup_cosine(4, 12, floor=0.1, ramp_steps=5)
    expected = {
        0: 0.2,
        1: 0.4,
        2: 0.6,
        3: 0.8,  # one notch below full lr at the last warm-up step
        4: 1.0,
        6: 0.1 + 0.9 * 0.5 * (1 + R2),
        8: 0.1 + 0.9 * 0.5,  # 0.55
        12: 0.1,
        30: 0.1,
    }
    for step, want in expected.items():
        assert f(step) == pytest.approx(want, abs=1e-12), step


def test_no_warmup_starts_at_full_lr():
    f = warmup_cosine(0, 4)
    assert [f(s) for s in (0, 2, 4)] == pytest.approx([1.0, 0.5, 0.0], abs=1e-12)


def test_lambda_lr_applies_the_factors_to_the_peak_lr():
    # what the loops log as "lr" after step s (1-based) is peak * factor(s): here 1e-3 * (s + 1) / 4 in warm-up
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([p], lr=1e-3)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, warmup_cosine(4, 12))
    logged = []
    for _ in range(5):
        opt.step()
        sched.step()
        logged.append(sched.get_last_lr()[0])
    assert logged == pytest.approx([5e-4, 7.5e-4, 1e-3, 1e-3, 1e-3 * 0.5 * (1 + math.cos(math.pi / 8))])
