"""Reconstructor config: one dataclass, presets tiny / cpu / paper, validated on construction.

The image size and the allowed view counts are part of the model's identity: a checkpoint refuses
inputs of another size (the patch grid and the position tables are built for it).
"""

from __future__ import annotations

from dataclasses import dataclass

from gaudp.choices import OTHER_VIEW_MODES, SCALE_CAPS
from gaudp.config import register_presets
from gaudp.errors import BadInputError


@dataclass
class ReconConfig:
    """NoPoSplat-style model size and Gaussian parameterisation.

    other_views: how views 1..V-1 place their Gaussians in view 0's frame. "pose_depth" (default)
    predicts a per-view relative pose cam0_from_camv plus per-pixel depth along the view's own ray,
    which keeps every view's Gaussians pixel-aligned and is far easier to learn from scratch on a CPU
    than free xyz; "xyz" is NoPoSplat's r/|r| * expm1(|r|) point map in view 0's frame.
    """

    image_height: int = 32
    image_width: int = 40
    min_views: int = 2
    max_views: int = 4
    patch_size: int = 8
    enc_dim: int = 64
    enc_depth: int = 2
    enc_heads: int = 2
    dec_dim: int = 64
    dec_depth: int = 2
    dec_heads: int = 2
    mlp_ratio: float = 4.0
    head_channels: int = 16
    rope_base: float = 100.0
    other_views: str = "pose_depth"
    near: float = 0.05  # metres; depth is clamped to [near, far]
    far: float = 20.0
    init_depth: float = 1.0  # metres; the depth head starts here
    scale_px: float = 0.5  # initial Gaussian std-dev in pixels at its own depth
    max_scale: float = 0.1  # metres; NoPoSplat caps at 0.3 in baseline-1 units
    min_scale: float = 1e-4
    # How max_scale bounds a scale s. "soft": s * max / (max + s), whose gradient never vanishes.
    # "clamp": a hard clamp, what checkpoints written before this field used. Under "clamp", cpu
    # finetuning left the median Gaussian stuck at exactly max_scale (zero gradient), blurring every render.
    scale_cap: str = "soft"
    opacity_init: float = 0.8
    # colour = sigmoid(raw + logit(input pixel)): starts every Gaussian at its own pixel's colour. NoPoSplat
    # predicts colour from a feature skip only; from scratch on a CPU this residual saves most of the
    # steps otherwise spent learning to copy the input, so training goes to geometry at once.
    color_residual: bool = True

    def __post_init__(self) -> None:
        for name in ("image_height", "image_width"):
            v = getattr(self, name)
            if v % self.patch_size:
                raise BadInputError(
                    f"ReconConfig.{name}={v}: must be a multiple of patch_size={self.patch_size}"
                )
        if not 2 <= self.min_views <= self.max_views:
            raise BadInputError(
                f"ReconConfig: need 2 <= min_views <= max_views, got {self.min_views}, {self.max_views}"
            )
        for dim, heads, name in (
            (self.enc_dim, self.enc_heads, "enc"),
            (self.dec_dim, self.dec_heads, "dec"),
        ):
            if dim % heads or (dim // heads) % 4:
                raise BadInputError(
                    f"ReconConfig.{name}_dim={dim}: must split into {heads} heads of a multiple of 4"
                )
        if self.other_views not in OTHER_VIEW_MODES:
            raise BadInputError(
                f"ReconConfig.other_views={self.other_views!r}: expected one of {tuple(OTHER_VIEW_MODES)}"
            )
        if not 0 < self.near < self.init_depth < self.far:
            raise BadInputError("ReconConfig: need 0 < near < init_depth < far")
        if not 0 < self.opacity_init < 1:
            raise BadInputError(f"ReconConfig.opacity_init={self.opacity_init}: must be in (0, 1)")
        if not 0 < self.min_scale < self.max_scale:
            raise BadInputError("ReconConfig: need 0 < min_scale < max_scale")
        if self.scale_cap not in SCALE_CAPS:
            raise BadInputError(f"ReconConfig.scale_cap={self.scale_cap!r}: expected one of {SCALE_CAPS}")

    @property
    def grid(self) -> tuple[int, int]:
        return self.image_height // self.patch_size, self.image_width // self.patch_size


register_presets(
    ReconConfig,
    {
        "tiny": ReconConfig(),
        # Sized by measurement on the 2-core machine: 48x64 (the task cameras' 4:3 at half of 96x128),
        # patch 8, width 192: ~30 ms per 3-view reconstruct(), ~0.3 s forward+backward for a batch of 4.
        "cpu": ReconConfig(
            image_height=48,
            image_width=64,
            patch_size=8,
            enc_dim=192,
            enc_depth=4,
            enc_heads=4,
            dec_dim=192,
            dec_depth=4,
            dec_heads=4,
            head_channels=32,
        ),
        # NoPoSplat's ViTLarge_BaseDecoder at 256x256 (patch 16, RoPE100); DPT-lite heads of ~19 M each.
        "paper": ReconConfig(
            image_height=256,
            image_width=256,
            patch_size=16,
            enc_dim=1024,
            enc_depth=24,
            enc_heads=16,
            dec_dim=768,
            dec_depth=12,
            dec_heads=12,
            head_channels=32,
            max_views=4,
        ),
    },
)
