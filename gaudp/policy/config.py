"""Policy config: one dataclass tree for DP, GauDP (and its ablations), DP3 and the two Dense Policies, with
tiny/cpu/paper presets.

The `paper` preset is the paper's exact network (RoboFactory's UNet 256/512/1024, step embedding 128,
one GroupNorm ResNet-18 per agent camera at 240x320, To 3, H 8, Ta 6, DDPM-100); `cpu` was sized by
measurement on the 2-core machine; `tiny` is for unit tests. Kind-specific
defaults (DP3's DDIM with sample prediction) are applied by `make_policy_config`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from gaudp.config import preset, register_presets
from gaudp.errors import BadInputError
from gaudp.variants import Variant, get_variant

SAMPLERS = ("ddpm", "ddim")
PREDICTION_TYPES = ("epsilon", "sample")
GAUSSIAN_CHANNELS = 14  # means 3, opacity 1, log-scales 3, quats 4, colors 3 (dispatch.grid_channels)


@dataclass
class UnetConfig:
    """ConditionalUnet1D size (Diffusion Policy's network; RoboFactory's numbers in the paper preset).

    min_width_per_action: when > 0, level 0 is widened (to a multiple of n_groups) until it has at least
    this many channels per action dimension; the deeper levels keep their widths (`PolicyConfig` applies
    it for its arm count; 0 keeps down_dims). Why: the first level's skip is never consumed (as in the
    original), so the noisy H x A*8 window reaches the output only through the first downsampling,
    down_dims[0] x H/2 numbers. The cpu preset's 64 channels give 2 arms 2 of them per window entry; at 3
    and 4 arms (1.33 and 1) the denoiser does not learn to pass the window through, even at high noise,
    and its loss levels off 10-70x above the 2-arm tasks'. cpu's 4 per action dimension keeps 2 arms at
    64/128/256 and gives 3 and 4 arms 96 and 128 channels at level 0. Widening level 0 alone fits the
    copied-arm windows as well as the 2-arm ones (and better than widening every level, whose FiLM layers
    multiply). The paper's 256 channels leave 4 arms 4 numbers per entry, so its preset keeps
    RoboFactory's widths.
    """

    down_dims: tuple[int, ...] = (256, 512, 1024)
    step_embed_dim: int = 128
    kernel_size: int = 5
    n_groups: int = 8
    film_scale: bool = True
    min_width_per_action: int = 0

    def __post_init__(self) -> None:
        self.down_dims = tuple(int(d) for d in self.down_dims)
        if len(self.down_dims) < 2:
            raise BadInputError(f"UnetConfig.down_dims={self.down_dims}: need at least two levels")
        if any(d % self.n_groups for d in self.down_dims):
            raise BadInputError(
                f"UnetConfig.down_dims={self.down_dims}: each must divide by n_groups={self.n_groups}"
            )
        if self.step_embed_dim % 2 or self.kernel_size % 2 == 0:
            raise BadInputError("UnetConfig: step_embed_dim must be even and kernel_size odd")
        if self.min_width_per_action < 0:
            raise BadInputError(
                f"UnetConfig.min_width_per_action={self.min_width_per_action}: need >= 0",
                field="min_width_per_action",
            )

    def for_action_dim(self, action_dim: int) -> UnetConfig:
        """These widths with level 0 raised (to a multiple of n_groups) to min_width_per_action channels
        per action dimension; never narrower, so applying it twice is applying it once."""
        need = self.min_width_per_action * action_dim
        if need <= self.down_dims[0]:
            return self
        g = self.n_groups
        return dataclasses.replace(self, down_dims=(-(-need // g) * g, *self.down_dims[1:]))


@dataclass
class DiffusionConfig:
    """diffusers scheduler settings. DP/GauDP: DDPM epsilon; DP3: DDIM sample prediction, 10 steps."""

    sampler: str = "ddpm"
    num_train_timesteps: int = 100
    num_inference_steps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: str = "epsilon"
    clip_sample: bool = True

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise BadInputError(f"DiffusionConfig.sampler={self.sampler!r}: expected one of {SAMPLERS}")
        if self.prediction_type not in PREDICTION_TYPES:
            raise BadInputError(
                f"DiffusionConfig.prediction_type={self.prediction_type!r}: "
                f"expected one of {PREDICTION_TYPES}"
            )
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise BadInputError(
                f"DiffusionConfig.num_inference_steps={self.num_inference_steps}: "
                f"need 1..{self.num_train_timesteps}"
            )


@dataclass
class PointCloudConfig:
    """DP3 inputs: all agent cameras fused in the world frame, cropped to the workspace, FPS'd."""

    num_points: int = 1024
    use_color: bool = False
    crop_min: tuple[float, float, float] = (-0.8, -1.0, 0.005)  # world metres; z > 0 drops the table top
    crop_max: tuple[float, float, float] = (0.8, 1.0, 0.8)
    feature_dim: int = 64
    state_mlp: tuple[int, ...] = (64, 64)

    def __post_init__(self) -> None:
        self.crop_min = tuple(float(v) for v in self.crop_min)
        self.crop_max = tuple(float(v) for v in self.crop_max)
        self.state_mlp = tuple(int(v) for v in self.state_mlp)
        if self.num_points < 1 or any(a >= b for a, b in zip(self.crop_min, self.crop_max, strict=True)):
            raise BadInputError(
                "PointCloudConfig: need num_points >= 1 and crop_min < crop_max on every axis"
            )


@dataclass
class DenseConfig:
    """Dense Policy's action head (gaudp.policy.dense): one bidirectional transformer encoder, shared by
    every level of the coarse-to-fine expansion.

    `paper` is the authors' released head (the same in their 2-D and 3-D policies): width 512, which is
    their observation feature width, 4 layers of 8 heads with a 2048-wide GELU MLP, dropout 0.1, 30 % of the
    proprioception entries zeroed. Its transformer has 12.61 M parameters; with DP's per-camera ResNets
    (dense2d) the policy has 36.58 / 48.56 / 60.55 M for 2 / 3 / 4 arms, with DP3's point encoder
    (dense3d) 13.04 / 13.05 / 13.06 M. `cpu` is the same head at a quarter of the width (128, 4 heads,
    MLP 512, 4 layers): the factor DP's cpu preset shrinks its UNet and ResNets by. That makes dense2d
    2.31 M parameters with a train step of 0.5-0.9x DP's (batch 32, one thread, measured beside DP in
    benchmarks/policy_speed.py over several runs while both cores were busy): the ResNets dominate both,
    and the head costs about what DP's UNet does. dense3d is 1.06 M; its step is set by DP3's xyz + rgb
    point MLP (2.5x DP's, about what dp3/xyzrgb costs). `tiny` (width 32, 2 layers) is for tests.
    state_mask_ratio: the share of state entries zeroed, in training and at inference alike (the
    authors' proprioception masking keeps the head from copying the state forward; masking at inference
    too keeps its input distribution the one it was trained on).
    """

    d_model: int = 512
    num_layers: int = 4
    num_heads: int = 8
    ffn_dim: int = 2048
    dropout: float = 0.1
    state_mask_ratio: float = 0.3

    def __post_init__(self) -> None:
        for name in ("d_model", "num_layers", "num_heads", "ffn_dim"):
            if int(getattr(self, name)) < 1:
                raise BadInputError(f"DenseConfig: expected >= 1, got {getattr(self, name)}", field=name)
        if self.d_model % self.num_heads or self.d_model % 2:
            raise BadInputError(
                f"DenseConfig: d_model={self.d_model} must be even and divide by num_heads={self.num_heads}",
                field="d_model",
            )
        if not 0.0 <= self.dropout < 1.0:
            raise BadInputError(
                f"DenseConfig: expected 0 <= dropout < 1, got {self.dropout}", field="dropout"
            )
        if not 0.0 <= self.state_mask_ratio < 1.0:
            raise BadInputError(
                f"DenseConfig: expected 0 <= state_mask_ratio < 1, got {self.state_mask_ratio}",
                field="state_mask_ratio",
            )


@dataclass
class PolicyConfig:
    """Everything that decides a policy's architecture and its inputs.

    kind: dp | gaudp | dp3 | dense2d | dense3d; ablation: see ABLATIONS[kind] and the variant table in
    gaudp.variants (what each one feeds the encoder, in which frame, fused how, which action head).
    unet and diffusion size the diffusion head, dense the Dense Policy head; the other is unused. resnet_width is the ResNet-18 base width (64 = torchvision's). fusion_hidden and
    fusion_kernel size the GauDP prefuse conv (64 / 3x3 gives ~10k parameters, the paper's figure; the
    cpu preset uses 16 / 1x1 because a full-resolution 3x3 conv costs more than its width-16 ResNet).
    image_dropout: in training only, the share of (sample, camera) pairs whose image is blanked (the
    normalised image set to 0, its mean colour) before it meets its Gaussian grid, so the grid alone must
    carry that view. 0 is the paper's recipe. A trained GauDP may learn to leave its grids unread when the
    image already tells it enough (`gaudp-workbench reliance` measures it); this is the knob for testing
    whether the grids can steer the policy when they have to. Only for variants that fuse images with grids.
    """

    kind: str = "dp"
    ablation: str = "none"
    num_arms: int = 2
    image_height: int = 240
    image_width: int = 320
    n_obs_steps: int = 3
    horizon: int = 8
    n_action_steps: int = 6
    arm_dim: int = 8
    resnet_width: int = 64
    imagenet_norm: bool = True
    fusion_hidden: int = 64
    fusion_kernel: int = 3
    image_dropout: float = 0.0
    unet: UnetConfig = field(default_factory=UnetConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    points: PointCloudConfig = field(default_factory=PointCloudConfig)
    dense: DenseConfig = field(default_factory=DenseConfig)

    def __post_init__(self) -> None:
        get_variant(self.kind, self.ablation)  # refuses an unknown kind or ablation by its flag
        if self.num_arms < 1:
            raise BadInputError(f"PolicyConfig.num_arms={self.num_arms}: need >= 1")
        self.unet = self.unet.for_action_dim(self.action_dim)
        levels = len(self.unet.down_dims)
        if self.horizon < 1:
            raise BadInputError(f"PolicyConfig.horizon={self.horizon}: need >= 1", field="horizon")
        if self.head == "diffusion" and self.horizon % (2 ** (levels - 1)):
            raise BadInputError(
                f"PolicyConfig.horizon={self.horizon}: must divide by {2 ** (levels - 1)} "
                f"for {levels} UNet levels"
            )
        if not 1 <= self.n_action_steps <= self.horizon - self.n_obs_steps + 1:
            raise BadInputError(
                f"PolicyConfig.n_action_steps={self.n_action_steps}: need 1..horizon - n_obs_steps + 1 "
                f"= {self.horizon - self.n_obs_steps + 1}"
            )
        if not 0.0 <= self.image_dropout < 1.0:
            raise BadInputError(
                f"PolicyConfig.image_dropout={self.image_dropout}: need 0 <= p < 1", field="image_dropout"
            )
        if self.image_dropout and not (self.uses_image and self.uses_gaussians):
            raise BadInputError(
                f"PolicyConfig.image_dropout={self.image_dropout}: {self.variant.name} does not fuse images "
                "with Gaussian grids, so a blanked image would leave it nothing of that view",
                field="image_dropout",
            )
        if self.fusion_kernel % 2 == 0:
            raise BadInputError(f"PolicyConfig.fusion_kernel={self.fusion_kernel}: must be odd")
        if self.resnet_width < 1 or self.image_height < 16 or self.image_width < 16:
            raise BadInputError("PolicyConfig: resnet_width >= 1 and images of at least 16x16 are required")

    @property
    def action_dim(self) -> int:
        return self.num_arms * self.arm_dim

    @property
    def image_size(self) -> tuple[int, int]:
        return (self.image_height, self.image_width)

    @property
    def action_start(self) -> int:
        """Index of the first executed action in the predicted window (the current step, To - 1)."""
        return self.n_obs_steps - 1

    @property
    def variant(self) -> Variant:
        """What this (kind, ablation) is: inputs, dispatch frame, fusion (gaudp.variants)."""
        return get_variant(self.kind, self.ablation)

    @property
    def head(self) -> str:
        """How the action window is generated: "diffusion" or "dense" (gaudp.variants.HEADS)."""
        return self.variant.head

    @property
    def uses_points(self) -> bool:
        """The observation is DP3's fused world-frame point cloud (dp3, dense3d)."""
        return self.variant.fusion == "points"

    @property
    def uses_gaussians(self) -> bool:
        return self.variant.uses_gaussians

    @property
    def uses_image(self) -> bool:
        return self.variant.uses_image


_BASE = {
    "paper": PolicyConfig(),
    "cpu": PolicyConfig(
        image_height=48,
        image_width=64,
        resnet_width=16,
        fusion_hidden=16,
        fusion_kernel=1,
        unet=UnetConfig(down_dims=(64, 128, 256), min_width_per_action=4),
        points=PointCloudConfig(num_points=512),
        dense=DenseConfig(d_model=128, num_layers=4, num_heads=4, ffn_dim=512),
    ),
    "tiny": PolicyConfig(
        image_height=32,
        image_width=40,
        resnet_width=8,
        fusion_hidden=8,
        unet=UnetConfig(down_dims=(16, 32, 64), step_embed_dim=16, n_groups=4),
        diffusion=DiffusionConfig(num_inference_steps=10),
        points=PointCloudConfig(num_points=128, feature_dim=32, state_mlp=(32, 32)),
        dense=DenseConfig(d_model=32, num_layers=2, num_heads=4, ffn_dim=64),
    ),
}
register_presets(PolicyConfig, _BASE)


def make_policy_config(
    kind: str = "dp", preset_name: str = "cpu", num_arms: int = 2, ablation: str = "none", **overrides
) -> PolicyConfig:
    """The preset for `kind`: DP3 gets DDIM with sample prediction and 10 inference steps (DP3's recipe);
    point clouds carry colour where the variant says so (dp3/xyzrgb, dense3d)."""
    base = preset(PolicyConfig, preset_name)
    diffusion = base.diffusion
    points = dataclasses.replace(base.points, use_color=get_variant(kind, ablation).point_color)
    if kind == "dp3":
        diffusion = dataclasses.replace(
            diffusion, sampler="ddim", prediction_type="sample", num_inference_steps=10
        )
    fields_ = dict(kind=kind, ablation=ablation, num_arms=num_arms, diffusion=diffusion, points=points)
    if get_variant(kind, ablation).widened:
        from gaudp.policy.params import large_unet

        fields_["unet"] = large_unet(preset_name, num_arms)
    fields_.update(overrides)
    return dataclasses.replace(base, **fields_)
