"""Observation feature extractors: GroupNorm ResNet-18, DP3's point MLP, the state MLP, GauDP's prefuse conv.

The ResNet is torchvision's topology (its BasicBlock, stem, strides, init) with a configurable base
width, GroupNorm(C/16) instead of BatchNorm (EMA and batch statistics do not mix) and no fc: the
output is the average-pooled layer4 feature, 8 * width wide (512 at width 64 = torchvision's).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models.resnet import BasicBlock

from gaudp.policy.point_pool import max_over_points

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


def group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // 16), channels)


class ResNet18GN(nn.Module):
    """images (N, C_in, H, W) -> features (N, 8 * width)."""

    def __init__(self, width: int = 64, in_channels: int = 3) -> None:
        super().__init__()
        self.out_dim = 8 * width
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, width, 7, 2, 3, bias=False),
            group_norm(width),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )
        layers, c_in = [], width
        for i, c in enumerate((width, 2 * width, 4 * width, 8 * width)):
            stride = 1 if i == 0 else 2
            down = None
            if stride != 1 or c_in != c:
                down = nn.Sequential(nn.Conv2d(c_in, c, 1, stride, bias=False), group_norm(c))
            layers.append(
                nn.Sequential(
                    BasicBlock(c_in, c, stride, down, norm_layer=group_norm),
                    BasicBlock(c, c, norm_layer=group_norm),
                )
            )
            c_in = c
        self.layers = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.GroupNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(self.layers(self.stem(x))).flatten(1)


class ImageNorm(nn.Module):
    """[0, 1] RGB -> ImageNet-standardised (Diffusion Policy's per-key transform; no second [-1, 1] map)."""

    def __init__(self, enabled: bool = True) -> None:
        super().__init__()
        self.enabled = enabled
        self.register_buffer("mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std if self.enabled else x * 2 - 1


class PrefuseConv(nn.Module):
    """GauDP's pixel-level synergy: cat(image 3, Gaussian grid C_g) -> kxk conv -> ReLU -> 1x1 conv -> 3.

    The output is added to the image (a residual), so the ResNet stem after it is DP's unchanged and
    the module is the only parameter delta over DP: (3 + C_g) * 9 * hidden + hidden + 3 * hidden + 3
    = 10,051 for C_g = 14, hidden 64. One module shared by all agents (the paper's delta does not
    grow with the arm count). images (N, 3, H, W), grid (N, C_g, H, W) -> (N, 3, H, W).
    """

    def __init__(self, grid_channels: int, hidden: int = 64, kernel: int = 3) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3 + grid_channels, hidden, kernel, padding=kernel // 2),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, 3, 1),
        )

    def forward(self, image: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
        x = torch.cat([image, grid], dim=1)
        first, last = self.net[0], self.net[2]
        if first.kernel_size == (1, 1):
            # 1x1 convs are a per-pixel MLP; as matmuls over channels-last pixels they train ~3x faster on
            # CPU than mkldnn's few-channel convs (the same weights, so checkpoints do not change)
            h = F.relu(F.linear(x.permute(0, 2, 3, 1), first.weight.flatten(1), first.bias))
            return image + F.linear(h, last.weight.flatten(1), last.bias).permute(0, 3, 1, 2)
        return image + self.net(x)


class PointMLP(nn.Module):
    """DP3's encoder. xyz: 3->64->128->256 (LayerNorm+ReLU), max-pool, Linear 256->out + LayerNorm.
    xyzrgb: 6->64->128->256->512 (no activation after the last), max-pool, Linear 512->out + LayerNorm.
    points (..., P, 3 or 6) -> (..., out_dim)."""

    def __init__(self, in_dim: int = 3, out_dim: int = 64) -> None:
        super().__init__()
        self.out_dim = out_dim
        if in_dim == 3:
            widths, last_act = (64, 128, 256), True
        else:
            widths, last_act = (64, 128, 256, 512), False
        layers, c = [], in_dim
        for i, w in enumerate(widths):
            layers.append(nn.Linear(c, w))
            if i < len(widths) - 1 or last_act:
                layers += [nn.LayerNorm(w), nn.ReLU()]
            c = w
        self.mlp = nn.Sequential(*layers)
        self.proj = nn.Sequential(nn.Linear(c, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        lead, (p, d) = points.shape[:-2], points.shape[-2:]
        # the max-pool's backward reaches only each channel's winning point: autograd runs on those alone
        pooled = max_over_points(self.mlp, points.reshape(-1, p, d))  # (N, width)
        return self.proj(pooled).reshape(*lead, self.out_dim)


def mlp(in_dim: int, widths: tuple[int, ...]) -> nn.Sequential:
    """Linear/ReLU stack without a final activation (DP3's state MLP)."""
    layers, c = [], in_dim
    for i, w in enumerate(widths):
        layers.append(nn.Linear(c, w))
        if i < len(widths) - 1:
            layers.append(nn.ReLU())
        c = w
    return nn.Sequential(*layers)
