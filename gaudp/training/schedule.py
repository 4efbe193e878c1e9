"""The learning-rate schedule every training loop uses: a linear warm-up, then a cosine decay to a floor."""

from __future__ import annotations

import math
from collections.abc import Callable


def warmup_cosine(
    warmup_steps: int, total_steps: int, *, floor: float = 0.0, ramp_steps: int | None = None
) -> Callable[[int], float]:
    """The LR factor of each step (0-based, as torch's LambdaLR counts), to multiply the peak lr by.

        step < warmup_steps:  (step + 1) / ramp_steps                          linear warm-up
        otherwise:            floor + (1 - floor) * (1 + cos(pi * p)) / 2      cosine decay
                              p = min(1, (step - warmup_steps) / max(1, total_steps - warmup_steps))

    The decay starts at factor 1 on step `warmup_steps` and reaches `floor` at `total_steps`, staying there.
    `ramp_steps` (default `warmup_steps`) sets the warm-up's slope: with the default the ramp reaches the
    full lr on its last step; with `warmup_steps + 1` (the reconstructor's loops) it stops one notch below,
    so full lr comes first with the decay. Each loop keeps the exact factors its saved runs were trained
    with, so a resumed run repeats an uninterrupted one. The result is a plain function: LambdaLR stores
    no state for it, so a checkpoint's scheduler state does not depend on it.
    """
    ramp = max(1, warmup_steps if ramp_steps is None else ramp_steps)
    decay = max(1, total_steps - warmup_steps)

    def factor(step: int) -> float:
        if step < warmup_steps:
            return (step + 1) / ramp
        progress = min(1.0, (step - warmup_steps) / decay)
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))

    return factor
