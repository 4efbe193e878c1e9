"""Observation encoders: normalised observations -> the UNet's global conditioning vector (B, G).

DP, GauDP and DP3 differ only here. Per observation step the feature is
[view 0 features, ..., view V-1 features, state]; the To steps are flattened, so G = To * (per step).
"""

from __future__ import annotations

import torch
from torch import nn

from gaudp.policy.config import GAUSSIAN_CHANNELS, PolicyConfig
from gaudp.policy.encoders import ImageNorm, PointMLP, PrefuseConv, ResNet18GN, mlp


class ImageObsEncoder(nn.Module):
    """DP (one ResNet per agent camera) and GauDP with its ablations.

    Inputs: rgb (B, To, V, 3, H, W) in [0, 1] or None, grids (B, To, V, C_g, H, W) normalised or None,
    state (B, To, A*8) normalised; image_keep (B, V) or None (see forward). The mode is the variant's fusion (gaudp.variants): prefuse:
    fused = prefuse(image, grid) then the view's ResNet; separate: a second ResNet per view encodes the
    grid and the two features are concatenated; grid_only: a grid stem (C_g -> 3) replaces the image;
    image: DP.
    """

    def __init__(self, cfg: PolicyConfig, num_views: int) -> None:
        super().__init__()
        self.cfg, self.num_views = cfg, num_views
        w = cfg.resnet_width
        self.image_norm = ImageNorm(cfg.imagenet_norm)
        self.mode = cfg.variant.fusion
        self.backbones = nn.ModuleList([ResNet18GN(w) for _ in range(num_views)])
        per_view = self.backbones[0].out_dim
        if self.mode == "prefuse":
            self.prefuse = PrefuseConv(GAUSSIAN_CHANNELS, cfg.fusion_hidden, cfg.fusion_kernel)
        elif self.mode == "grid_only":
            self.grid_stem = nn.Sequential(
                nn.Conv2d(
                    GAUSSIAN_CHANNELS, cfg.fusion_hidden, cfg.fusion_kernel, padding=cfg.fusion_kernel // 2
                ),
                nn.ReLU(inplace=True),
                nn.Conv2d(cfg.fusion_hidden, 3, 1),
            )
        elif self.mode == "separate":
            self.grid_backbones = nn.ModuleList([ResNet18GN(w, GAUSSIAN_CHANNELS) for _ in range(num_views)])
            per_view *= 2
        self.out_dim = cfg.n_obs_steps * (num_views * per_view + cfg.action_dim)

    def forward(
        self,
        state: torch.Tensor,
        rgb: torch.Tensor | None,
        grids: torch.Tensor | None,
        image_keep: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """image_keep: (B, V), 0 where a view's normalised image is blanked before it meets its grid
        (PolicyConfig.image_dropout, in training), 1 where it stays; None keeps every image."""
        b, to = state.shape[:2]
        feats = []
        for v in range(self.num_views):
            if self.mode == "grid_only":
                x = self.grid_stem(grids[:, :, v].flatten(0, 1))
            else:
                x = self.image_norm(rgb[:, :, v].flatten(0, 1))
                if image_keep is not None:  # (B, V) -> (B*To, 1, 1, 1): a blanked view stays blank over To
                    x = x * image_keep[:, v].to(x.dtype).repeat_interleave(to, 0).view(-1, 1, 1, 1)
                if self.mode == "prefuse":
                    x = self.prefuse(x, grids[:, :, v].flatten(0, 1))
            f = self.backbones[v](x)
            if self.mode == "separate":
                f = torch.cat([f, self.grid_backbones[v](grids[:, :, v].flatten(0, 1))], dim=-1)
            feats.append(f.unflatten(0, (b, to)))
        return torch.cat([*feats, state], dim=-1).flatten(1)


class PointObsEncoder(nn.Module):
    """DP3: points (B, To, P, 3|6) normalised xyz (+ rgb in [0, 1]), state (B, To, A*8) -> (B, To*(F+S))."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        pc = cfg.points
        self.points = PointMLP(6 if pc.use_color else 3, pc.feature_dim)
        self.state = mlp(cfg.action_dim, pc.state_mlp)
        self.out_dim = cfg.n_obs_steps * (pc.feature_dim + pc.state_mlp[-1])

    def forward(self, state: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        b, to = state.shape[:2]
        f = self.points(points.flatten(0, 1)).unflatten(0, (b, to))
        return torch.cat([f, self.state(state)], dim=-1).flatten(1)
