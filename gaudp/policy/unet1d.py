"""ConditionalUnet1D: Diffusion Policy's temporal UNet with FiLM conditioning, global conditioning only.

Kept faithful on purpose (parameter counts are pinned to the paper): every up level upsamples and the
first level's skip is never consumed, exactly as in the original and in LeRobot.
Shapes: sample (B, H, Da), timestep (B,) or scalar, global_cond (B, G) -> (B, H, Da).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from gaudp.policy.config import UnetConfig


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=t.device) * (-math.log(10000) / (half - 1)))
        arg = t.float()[:, None] * freq[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int) -> None:
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish()
        )


class CondResBlock1D(nn.Module):
    """Two conv blocks with FiLM (per-channel scale and bias from the cond vector) between them."""

    def __init__(
        self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int, film_scale: bool
    ) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(c_in, c_out, kernel, groups), Conv1dBlock(c_out, c_out, kernel, groups)]
        )
        self.film_scale = film_scale
        self.c_out = c_out
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, c_out * 2 if film_scale else c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.blocks[0](x)
        film = self.cond_encoder(cond)[..., None]
        if self.film_scale:
            scale, bias = film[:, : self.c_out], film[:, self.c_out :]
            h = h * scale + bias
        else:
            h = h + film
        return self.blocks[1](h) + self.residual(x)


class ConditionalUnet1D(nn.Module):
    def __init__(self, action_dim: int, global_cond_dim: int, cfg: UnetConfig) -> None:
        super().__init__()
        dsed, k, g, fs = cfg.step_embed_dim, cfg.kernel_size, cfg.n_groups, cfg.film_scale
        self.step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(), nn.Linear(dsed * 4, dsed)
        )
        cond_dim = dsed + global_cond_dim
        dims = [action_dim, *cfg.down_dims]
        pairs = list(zip(dims[:-1], dims[1:], strict=True))
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        CondResBlock1D(c_in, c_out, cond_dim, k, g, fs),
                        CondResBlock1D(c_out, c_out, cond_dim, k, g, fs),
                        nn.Conv1d(c_out, c_out, 3, 2, 1) if not last else nn.Identity(),
                    ]
                )
            )
        mid = cfg.down_dims[-1]
        self.mid = nn.ModuleList(
            [CondResBlock1D(mid, mid, cond_dim, k, g, fs), CondResBlock1D(mid, mid, cond_dim, k, g, fs)]
        )
        self.up = nn.ModuleList()
        for c_out, c_in in reversed(pairs[1:]):
            self.up.append(
                nn.ModuleList(
                    [
                        CondResBlock1D(c_in * 2, c_out, cond_dim, k, g, fs),
                        CondResBlock1D(c_out, c_out, cond_dim, k, g, fs),
                        nn.ConvTranspose1d(c_out, c_out, 4, 2, 1),
                    ]
                )
            )
        d0 = cfg.down_dims[0]
        self.final = nn.Sequential(Conv1dBlock(d0, d0, k, g), nn.Conv1d(d0, action_dim, 1))

    def forward(
        self, sample: torch.Tensor, timestep: torch.Tensor | int, global_cond: torch.Tensor
    ) -> torch.Tensor:
        x = sample.transpose(1, 2)  # (B, Da, H)
        t = torch.as_tensor(timestep, device=sample.device)
        if t.dim() == 0:
            t = t[None]
        t = t.expand(sample.shape[0])
        cond = torch.cat([self.step_encoder(t), global_cond], dim=-1)
        skips = []
        for res1, res2, downsample in self.down:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, cond)
        for res1, res2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(res2(res1(x, cond), cond))
        return self.final(x).transpose(1, 2)
