"""Stopping a run whose loss is NaN or Inf, before the update that would spread it into the weights."""

from __future__ import annotations

import math
import os
from pathlib import Path

from gaudp.errors import GaudpError


class TrainingDivergedError(GaudpError):
    """The loss became NaN or Inf; the run stopped before the update, so its last checkpoint is untouched."""


def check_finite_loss(loss: float, *, step: int, run_dir: str | os.PathLike, last_good: Path | None) -> None:
    """Raise TrainingDivergedError when `loss` (of `step`, 1-based: the step it would have completed) is
    not finite. Called before backward/step, so nothing of this step reaches the weights or the disk."""
    if math.isfinite(loss):
        return
    kept = f"the last good checkpoint {last_good} is intact" if last_good else "no checkpoint was saved yet"
    raise TrainingDivergedError(
        f"{run_dir}: loss is {loss} at step {step}; stopped before the update, {kept} "
        f"(try a lower --lr, or look for NaN/Inf in the data)"
    )
