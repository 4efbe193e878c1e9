"""ConditionalUnet1D: Diffusion Policy's temporal UNet with FiLM conditioning, global conditioning only.

Kept faithful on purpose (parameter counts are pinned to the paper): every up level upsamples and the
first level's skip is never consumed, exactly as in the original and in LeRobot.
Shapes: sample (B, H, Da), timestep (B,) or scalar, global_cond (B, G) -> (B, H, Da).

Sampling runs the UNet 10-100 times on one global condition. Every FiLM layer is Linear(Mish([step; global])),
which splits into a step part and a global part; `film_cache(global_cond)` computes the global parts once
and the passes that take it add only the step parts (the FiLM layers read most of the UNet's weights at
batch 1). Training keeps the single fused Linear.
At batch 1 PyTorch sends these short convolutions to its native kernel, 4-7x slower than the same product as
one matmul (256 channels, length 2: 456 vs 100 us on this CPU), so `Conv1d` runs them as im2col + addmm
on CPU whenever no gradient is taken; training, and any GPU, keep PyTorch's convolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from gaudp.errors import BadInputError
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


class Conv1d(nn.Conv1d):
    """nn.Conv1d (same parameters and state dict) that, without autograd on CPU, computes as im2col + addmm."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (
            torch.is_grad_enabled()
            or x.device.type != "cpu"  # measured on CPU only; cuDNN's kernels (and TF32) stay on GPUs
            or x.dim() != 3
            or self.groups != 1
            or self.dilation != (1,)
            or isinstance(self.padding, str)
            or self.padding_mode != "zeros"
        ):
            return super().forward(x)
        (k,), (stride,), (pad,) = self.kernel_size, self.stride, self.padding
        b, c, _ = x.shape
        cols = F.pad(x, (pad, pad)).unfold(2, k, stride)  # (B, C, L_out, k)
        n = cols.shape[2]
        cols = cols.permute(0, 2, 1, 3).reshape(b * n, c * k)  # rows: (batch, position); cols: (channel, tap)
        w = self.weight.reshape(self.out_channels, c * k)
        y = torch.addmm(self.bias, cols, w.T) if self.bias is not None else cols @ w.T
        return y.reshape(b, n, self.out_channels).transpose(1, 2)  # (B, C_out, L_out)


class Conv1dBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int) -> None:
        super().__init__(
            Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish()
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
        self.residual = Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """x (B, C_in, H), film (B, 2 C_out or C_out): this block's cond_encoder output."""
        h = self.blocks[0](x)
        film = film[..., None]
        if self.film_scale:
            scale, bias = film[:, : self.c_out], film[:, self.c_out :]
            h = h * scale + bias
        else:
            h = h + film
        return self.blocks[1](h) + self.residual(x)


@dataclass
class FilmCache:
    """Every FiLM layer's global part, for one global condition. step_weight (sum F, Ds) stacks the layers'
    step columns; global_film (B, sum F) is W_global Mish(global_cond) + bias; sizes are the layers' F."""

    blocks: list[CondResBlock1D]
    step_weight: torch.Tensor
    global_film: torch.Tensor
    sizes: list[int]

    def films(self, step_embedding: torch.Tensor) -> dict[CondResBlock1D, torch.Tensor]:
        """(B, Ds) -> each block's film (B, F): one matmul for all blocks."""
        out = torch.addmm(self.global_film, F.mish(step_embedding), self.step_weight.T)
        return dict(zip(self.blocks, out.split(self.sizes, dim=1), strict=True))


class ConditionalUnet1D(nn.Module):
    def __init__(self, action_dim: int, global_cond_dim: int, cfg: UnetConfig) -> None:
        super().__init__()
        dsed, k, g, fs = cfg.step_embed_dim, cfg.kernel_size, cfg.n_groups, cfg.film_scale
        self.step_embed_dim = dsed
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
                        Conv1d(c_out, c_out, 3, 2, 1) if not last else nn.Identity(),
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
        self.final = nn.Sequential(Conv1dBlock(d0, d0, k, g), Conv1d(d0, action_dim, 1))

    def film_cache(self, global_cond: torch.Tensor) -> FilmCache:
        """The FiLM layers' global parts for global_cond (B, G), for the passes of one sampling run. Each
        layer's global columns are used in place (a slice): stacking them would copy most of the UNet."""
        blocks = [m for m in self.modules() if isinstance(m, CondResBlock1D)]
        linears = [b.cond_encoder[1] for b in blocks]
        ds = self.step_embed_dim
        g = F.mish(global_cond)
        return FilmCache(
            blocks=blocks,
            step_weight=torch.cat([lin.weight[:, :ds] for lin in linears]),  # (sum F, Ds): small
            global_film=torch.cat([F.linear(g, lin.weight[:, ds:], lin.bias) for lin in linears], dim=1),
            sizes=[lin.out_features for lin in linears],
        )

    def forward(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor | int,
        global_cond: torch.Tensor | None = None,
        film_cache: FilmCache | None = None,
    ) -> torch.Tensor:
        """Either global_cond (B, G) or a film_cache made from it; the same output to float rounding."""
        x = sample.transpose(1, 2)  # (B, Da, H)
        t = torch.as_tensor(timestep, device=sample.device)
        if t.dim() == 0:
            t = t[None]
        t = t.expand(sample.shape[0])
        step = self.step_encoder(t)
        if film_cache is None and global_cond is None:
            raise BadInputError("ConditionalUnet1D: pass global_cond (B, G) or a film_cache made from it")
        if film_cache is not None:
            films = film_cache.films(step)
            film = films.__getitem__
        else:
            cond = torch.cat([step, global_cond], dim=-1)

            def film(block: CondResBlock1D) -> torch.Tensor:
                return block.cond_encoder(cond)

        skips = []
        for res1, res2, downsample in self.down:
            x = res1(x, film(res1))
            x = res2(x, film(res2))
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, film(block))
        for res1, res2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = res1(x, film(res1))
            x = upsample(res2(x, film(res2)))
        return self.final(x).transpose(1, 2)
