"""EMA of a policy's trainable parameters (Diffusion Policy's warm-up decay), kept as shadow tensors.

Shadows instead of a deep copy: the frozen reconstructor inside GauDP would otherwise be duplicated.
decay(k) = 1 - (1 + s / inv_gamma) ** -power with s = max(0, k - update_after_step - 1), clamped.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn


def ema_decay(
    step: int,
    power: float = 0.75,
    inv_gamma: float = 1.0,
    max_value: float = 0.9999,
    min_value: float = 0.0,
    update_after_step: int = 0,
) -> float:
    s = max(0, step - update_after_step - 1)
    if s <= 0:
        return 0.0
    return float(min(max(1 - (1 + s / inv_gamma) ** -power, min_value), max_value))


class EMA:
    def __init__(self, model: nn.Module, power: float = 0.75, max_value: float = 0.9999) -> None:
        self.power, self.max_value = power, max_value
        self.step = 0
        self.shadow = {n: p.detach().clone() for n, p in model.named_parameters() if p.requires_grad}

    @torch.no_grad()
    def update(self, model: nn.Module) -> float:
        self.step += 1
        decay = ema_decay(self.step, self.power, max_value=self.max_value)
        for n, p in model.named_parameters():
            if n in self.shadow:
                self.shadow[n].lerp_(p.detach(), 1.0 - decay)
        return decay

    @torch.no_grad()
    def copy_to(self, model: nn.Module) -> None:
        params = dict(model.named_parameters())
        for n, s in self.shadow.items():
            params[n].copy_(s)

    @contextlib.contextmanager
    def applied(self, model: nn.Module):
        """Temporarily swap the EMA weights in (for evaluation during training)."""
        backup = {n: p.detach().clone() for n, p in model.named_parameters() if n in self.shadow}
        self.copy_to(model)
        try:
            yield model
        finally:
            with torch.no_grad():
                params = dict(model.named_parameters())
                for n, b in backup.items():
                    params[n].copy_(b)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return dict(self.shadow)

    def load_state_dict(self, state: dict[str, torch.Tensor], step: int) -> None:
        missing = set(self.shadow) - set(state)
        if missing:
            from gaudp.errors import CorruptArtifactError

            raise CorruptArtifactError(
                f"EMA weights lack {len(missing)} parameters, e.g. {sorted(missing)[0]!r}"
            )
        for n in self.shadow:
            self.shadow[n] = state[n].to(self.shadow[n].device, self.shadow[n].dtype).clone()
        self.step = step
