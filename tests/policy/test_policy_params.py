"""Parameter counts come from the models; LargeDP is DP widened to GauDP-full's size."""

from __future__ import annotations

import dataclasses

import pytest

from gaudp.config import from_dict, to_dict
from gaudp.errors import BadInputError
from gaudp.policy.config import PolicyConfig, UnetConfig, make_policy_config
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


def test_cpu_unet_widens_with_the_arms_and_the_paper_keeps_its_widths():
    """cpu widens level 0 to 4 channels per action dimension (2 arms: the shipped checkpoints' 64); the paper
    preset keeps RoboFactory's 256/512/1024 at every arm count; applying the rule again changes nothing."""
    widths = {a: make_policy_config("dp", "cpu", a).unet.down_dims for a in (1, 2, 3, 4)}
    assert widths == {1: (64, 128, 256), 2: (64, 128, 256), 3: (96, 128, 256), 4: (128, 128, 256)}
    for a in (2, 3, 4):
        assert make_policy_config("gaudp", "paper", a).unet.down_dims == (256, 512, 1024)
    cfg = make_policy_config("gaudp", "cpu", 3)
    assert from_dict(PolicyConfig, to_dict(cfg)) == cfg
    assert dataclasses.replace(cfg, num_arms=1).unet == cfg.unet  # the local ablation's arms: never narrower
    # a config saved before the rule existed (no field) loads at the widths it was trained with
    old = to_dict(cfg)
    old["unet"] = {k: v for k, v in old["unet"].items() if k != "min_width_per_action"}
    old["unet"]["down_dims"] = [64, 128, 256]
    assert from_dict(PolicyConfig, old).unet.down_dims == (64, 128, 256)
    with pytest.raises(BadInputError, match="min_width_per_action"):
        UnetConfig(min_width_per_action=-1)


def test_large_dp_keeps_its_ratio_to_dp_where_dp_widens_with_the_arms():
    ratios = set()
    for a in (2, 3, 4):
        dp, large = (make_policy_config("dp", "cpu", a, abl).unet.down_dims for abl in ("none", "large"))
        ratios.add(large[0] / dp[0])
        assert all(w > d for w, d in zip(large, dp, strict=True))
    assert max(ratios) - min(ratios) < 0.1  # one factor, each width rounded to a multiple of n_groups
