"""Diffusion policies (DP, GauDP and its ablations, DP3), the Dense Policies (dense2d, dense3d) and the one
trainer they share."""

from gaudp.policy.checkpoint import load_policy
from gaudp.policy.config import PolicyConfig, make_policy_config
from gaudp.policy.dense import DensePolicy
from gaudp.policy.dispatch import Reconstructor, dispatch, gaussian_grid, reconstruct_grids
from gaudp.policy.policy import (
    GRIDS,
    DiffusionPolicy,
    LocalDiffusionPolicy,
    PolicyBase,
    build_policy,
    count_parameters,
)
from gaudp.policy.trainer import TrainConfig, TrainingDivergedError, TrainResult, train
from gaudp.variants import ABLATIONS, POLICY_KINDS, VARIANTS, Variant, get_variant

__all__ = [
    "ABLATIONS",
    "GRIDS",
    "POLICY_KINDS",
    "VARIANTS",
    "Variant",
    "get_variant",
    "DensePolicy",
    "DiffusionPolicy",
    "LocalDiffusionPolicy",
    "PolicyBase",
    "PolicyConfig",
    "Reconstructor",
    "build_policy",
    "count_parameters",
    "dispatch",
    "gaussian_grid",
    "make_policy_config",
    "reconstruct_grids",
    "load_policy",
    "TrainConfig",
    "TrainingDivergedError",
    "TrainResult",
    "train",
]
