"""`--device auto|cpu|cuda|cuda:N` -> a torch.device, with one clear line for a device that is not there."""

from __future__ import annotations

import torch

from gaudp.errors import BadInputError


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """auto: the first CUDA device when one is visible, else the CPU."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise BadInputError(f"{device!r}: expected auto, cpu, cuda or cuda:N", field="device") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise BadInputError(f"{device}: no CUDA device is visible (use auto or cpu)", field="device")
    return dev
