"""Noise schedules and the sampling loop, on diffusers' DDPM/DDIM schedulers (Diffusion Policy's settings).

The denoiser is any callable (noisy (B, H, Da), timestep, cond (B, G)) -> (B, H, Da). Randomness enters
only through an explicit torch.Generator or an explicit initial noise tensor, so sampling is reproducible.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from diffusers import DDIMScheduler, DDPMScheduler

from gaudp.policy.config import DiffusionConfig


def make_scheduler(cfg: DiffusionConfig, sampler: str | None = None) -> DDPMScheduler | DDIMScheduler:
    """A fresh scheduler (schedulers hold per-call state, so one per sampling loop)."""
    common = dict(
        num_train_timesteps=cfg.num_train_timesteps,
        beta_schedule=cfg.beta_schedule,
        clip_sample=cfg.clip_sample,
        prediction_type=cfg.prediction_type,
    )
    if (sampler or cfg.sampler) == "ddpm":
        return DDPMScheduler(variance_type="fixed_small", **common)
    return DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **common)


def flush_denormals() -> bool:
    """Treat subnormal floats as zero in this process (x86 FTZ/DAZ); returns whether the CPU supports it.

    At inference the UNet's activations reach subnormal values, and their slow paths cost a DDPM-100 call
    measurably: 508 -> 486 ms for DP and 525 -> 491 ms for GauDP's UNet loop (1 thread, interleaved
    medians), which erased the gap between the two. Rollouts (gaudp.evaluate) and the speed benchmark
    turn it on; results change only below 1e-38.
    """
    return bool(torch.set_flush_denormal(True))


def randn(
    shape: tuple[int, ...], generator: torch.Generator | None, device, dtype=torch.float32
) -> torch.Tensor:
    """Normal noise drawn on the generator's device, then moved: same numbers whatever `device` is."""
    gdev = generator.device if generator is not None else device
    return torch.randn(shape, generator=generator, device=gdev, dtype=dtype).to(device)


@torch.no_grad()
def sample(
    denoiser: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor],
    cond: torch.Tensor,
    shape: tuple[int, int, int],
    cfg: DiffusionConfig,
    *,
    generator: torch.Generator | None = None,
    noise: torch.Tensor | None = None,
    num_inference_steps: int | None = None,
    sampler: str | None = None,
) -> torch.Tensor:
    """Denoise from N(0, I) to a normalised action window (B, H, Da) conditioned on cond (B, G)."""
    scheduler = make_scheduler(cfg, sampler)
    scheduler.set_timesteps(num_inference_steps or cfg.num_inference_steps)
    x = (
        noise.to(cond.device, cond.dtype)
        if noise is not None
        else randn(shape, generator, cond.device, cond.dtype)
    )
    for t in scheduler.timesteps:
        out = denoiser(x, t.to(cond.device), cond)
        # DDPM's step draws its variance noise from `generator` (diffusers moves it to x's device).
        x = scheduler.step(out, t, x, generator=generator).prev_sample
    return x
