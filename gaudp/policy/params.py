"""Parameter counts of every policy variant, counted from the models themselves, and LargeDP's width.

Models are built on torch's "meta" device: shapes without storage, so the paper preset's 0.8 G-parameter
GauDP-full costs no memory to count. GauDP-full is the GauDP policy plus its reconstructor (the paper's
"GauDP-full"); the policy alone excludes the frozen reconstructor, as `count_parameters` does.

LargeDP is DP with every UNet level widened by one factor, chosen so that at two arms it has as many
parameters as GauDP-full (the paper: LargeDP 721 M vs GauDP-full 751 M at two arms); the same widths
serve three and four arms, where the UNet's FiLM layers grow with the conditioning (the paper's LargeDP
grows from 721 M to 1.19 G while GauDP-full grows from 751 M to 818 M).
"""

from __future__ import annotations

import dataclasses
from functools import cache

import torch

from gaudp.config import preset

LARGE_MATCH_ARMS = 2  # LargeDP's width is matched to GauDP-full at this arm count


def config_parameters(cfg) -> int:
    """The parameters of the policy a PolicyConfig builds, counted on the meta device (nothing allocated): a
    config with `--set` overrides counts as the architecture it really is."""
    from gaudp.policy.policy import build_policy, count_parameters

    with torch.device("meta"):
        return count_parameters(build_policy(cfg))


@cache
def policy_parameters(kind: str, preset_name: str, num_arms: int, ablation: str = "none") -> int:
    """The policy's own parameters (no reconstructor), as `make_policy_config` builds it."""
    from gaudp.policy.config import make_policy_config

    return config_parameters(make_policy_config(kind, preset_name, num_arms, ablation))


@cache
def recon_parameters(preset_name: str) -> int:
    """The reconstructor the preset's GauDP runs on (gaudp.recon.config's preset)."""
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel

    with torch.device("meta"):
        return sum(p.numel() for p in ReconModel(preset(ReconConfig, preset_name)).parameters())


def gaudp_full_parameters(preset_name: str, num_arms: int) -> int:
    return policy_parameters("gaudp", preset_name, num_arms) + recon_parameters(preset_name)


def _unet_parameters(action_dim: int, cond_dim: int, unet) -> int:
    from gaudp.policy.unet1d import ConditionalUnet1D

    with torch.device("meta"):
        return sum(p.numel() for p in ConditionalUnet1D(action_dim, cond_dim, unet).parameters())


def _widened(unet, factor: float):
    g = unet.n_groups
    return dataclasses.replace(
        unet, down_dims=tuple(max(g, round(d * factor / g) * g) for d in unet.down_dims)
    )


@cache
def large_factor(preset_name: str) -> float:
    """The one factor LargeDP widens every UNet level of DP by: the largest that keeps DP at or below
    GauDP-full's parameter count at LARGE_MATCH_ARMS arms.

    Only the UNet changes, so DP's count is its encoder's plus the UNet's; the factor is found by
    bisection on the UNet alone.
    """
    from gaudp.policy.config import make_policy_config
    from gaudp.policy.policy import build_policy

    base = make_policy_config("dp", preset_name, LARGE_MATCH_ARMS)
    with torch.device("meta"):
        cond_dim = build_policy(base).encoder.out_dim
    unet_base = _unet_parameters(base.action_dim, cond_dim, base.unet)
    budget = gaudp_full_parameters(preset_name, LARGE_MATCH_ARMS) - (
        policy_parameters("dp", preset_name, LARGE_MATCH_ARMS) - unet_base
    )
    lo, hi = 1.0, 2.0
    while _unet_parameters(base.action_dim, cond_dim, _widened(base.unet, hi)) <= budget:
        lo, hi = hi, hi * 2
    for _ in range(20):
        mid = (lo + hi) / 2
        fits = _unet_parameters(base.action_dim, cond_dim, _widened(base.unet, mid)) <= budget
        lo, hi = (mid, hi) if fits else (lo, mid)
    return lo


def large_unet(preset_name: str, num_arms: int = LARGE_MATCH_ARMS):
    """LargeDP's UNet for `num_arms`: DP's, widened by `large_factor`. Where DP keeps one width for every
    arm count (the paper and tiny presets) so does LargeDP, as in the paper; where DP's UNet widens with
    the arms (cpu: `UnetConfig.min_width_per_action`) LargeDP keeps the same ratio to it."""
    from gaudp.policy.config import make_policy_config

    dp = make_policy_config("dp", preset_name, num_arms).unet
    return _widened(dp, large_factor(preset_name))


def parameter_rows(preset_name: str, arms: tuple[int, ...] = (2, 3, 4)) -> dict[str, dict[int, int]]:
    """{row: {arms: parameters}} for the paper's parameter table: DP, GauDP (policy), LargeDP, GauDP-full."""
    return {
        "DP": {a: policy_parameters("dp", preset_name, a) for a in arms},
        "GauDP (policy)": {a: policy_parameters("gaudp", preset_name, a) for a in arms},
        "LargeDP": {a: policy_parameters("dp", preset_name, a, "large") for a in arms},
        "GauDP-full": {a: gaudp_full_parameters(preset_name, a) for a in arms},
    }
