"""Parameter counts come from the models; LargeDP is DP widened to GauDP-full's size."""

from __future__ import annotations

import pytest

from gaudp.policy.config import make_policy_config
from gaudp.policy.params import gaudp_full_parameters, parameter_rows, policy_parameters, recon_parameters


def test_large_dp_is_dp_widened_to_gaudp_full_at_two_arms():
    dp = make_policy_config("dp", "tiny", 2)
    large = make_policy_config("dp", "tiny", 2, "large")
    assert all(w > d for w, d in zip(large.unet.down_dims, dp.unet.down_dims, strict=True))
    assert large.resnet_width == dp.resnet_width and large.image_size == dp.image_size  # only the UNet grows
    target = gaudp_full_parameters("tiny", 2)
    got = policy_parameters("dp", "tiny", 2, "large")
    assert 0.97 * target <= got <= target
    # the same widths serve every arm count
    assert make_policy_config("dp", "tiny", 4, "large").unet == large.unet


def test_gaudp_full_is_policy_plus_reconstructor():
    rows = parameter_rows("tiny", (2, 3))
    for a in (2, 3):
        assert rows["GauDP-full"][a] == rows["GauDP (policy)"][a] + recon_parameters("tiny")
        assert rows["GauDP (policy)"][a] > rows["DP"][a]  # the prefuse conv
    assert rows["DP"][3] > rows["DP"][2]  # one more camera encoder and a wider action


@pytest.mark.slow
def test_paper_preset_matches_the_papers_policy_sizes():
    # the paper's parameter table: DP 129.949 M (2 arms), 197.130 M (4 arms); GauDP-policy adds 0.010 M
    for arms, paper_m in ((2, 129.949), (4, 197.130)):
        dp = policy_parameters("dp", "paper", arms) / 1e6
        assert abs(dp - paper_m) / paper_m < 0.005, (arms, dp)
        extra = policy_parameters("gaudp", "paper", arms) / 1e6 - dp
        assert abs(extra - 0.010) < 0.001, extra
