"""Per-dimension min-max normalisation to [-1, 1], kept as buffers so a checkpoint carries it.

Diffusion Policy's `limits` mode: y = x * scale + offset with scale = 2 / (max - min) and
offset = -1 - scale * min. A dimension whose range is below `range_eps` (a gripper that never moves,
an idle arm) gets scale 1 and offset -min, so it maps to 0 and round-trips exactly instead of
dividing by zero. Images use the fixed map [0, 1] -> [-1, 1] and are not fitted.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import nn

from gaudp.errors import BadInputError, MismatchError

_FIELDS = ("scale", "offset", "min", "max")


class LimitsNormalizer(nn.Module):
    """A dict of per-key affine maps over the last dimension. Fit once on every frame of the data.

    `load_state_dict` works on a fresh, unfitted instance: keys are created from the state dict.
    """

    def __init__(self, range_eps: float = 1e-4):
        super().__init__()
        self.range_eps = range_eps
        self._keys: list[str] = []

    @staticmethod
    def _buf(key: str, field: str) -> str:
        if "." in key or "__" in key:
            raise BadInputError(f"LimitsNormalizer: key {key!r} may not contain '.' or '__'")
        return f"{key}__{field}"

    def keys(self) -> list[str]:
        return list(self._keys)

    def __contains__(self, key: str) -> bool:
        return key in self._keys

    def fit(self, data: Mapping[str, np.ndarray | torch.Tensor]) -> LimitsNormalizer:
        """`data[key]` (..., D): statistics are taken over every leading dim, per last-dim element."""
        for key, x in data.items():
            x = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x, dtype=torch.float64)
            if x.numel() == 0:
                raise BadInputError(f"LimitsNormalizer.fit: {key!r} is empty")
            flat = x.reshape(-1, x.shape[-1])
            lo, hi = flat.min(0).values, flat.max(0).values
            rng = hi - lo
            const = rng < self.range_eps
            scale = torch.where(
                const, torch.ones_like(rng), 2.0 / torch.where(const, torch.ones_like(rng), rng)
            )
            offset = torch.where(const, -lo, -1.0 - scale * lo)
            self._set(key, {"scale": scale, "offset": offset, "min": lo, "max": hi})
        return self

    def _set(self, key: str, values: Mapping[str, torch.Tensor]) -> None:
        for f in _FIELDS:
            self.register_buffer(self._buf(key, f), values[f].to(torch.float32).clone())
        if key not in self._keys:
            self._keys.append(key)

    def _get(self, key: str, field: str) -> torch.Tensor:
        if key not in self._keys:
            raise MismatchError(f"normalizer: no statistics for {key!r}; fitted keys: {self._keys}")
        return getattr(self, self._buf(key, field))

    def normalize(self, key: str, x: torch.Tensor, dim: int = -1) -> torch.Tensor:
        """x * scale + offset along the fitted dimension `dim` (the last by default), so a channel dimension
        that is not the last (GauDP's grids, (..., 14, H, W)) is normalised in its own layout, with no
        strided moves and copies."""
        scale, offset = self._get(key, "scale"), self._get(key, "offset")
        if x.shape[dim] != scale.shape[0]:
            raise MismatchError(
                f"normalizer[{key!r}]: dim {dim} is {x.shape[dim]} != fitted {scale.shape[0]}"
            )
        tail = (1,) * (-dim - 1 if dim < 0 else x.dim() - dim - 1)
        return x * scale.to(x).view(-1, *tail) + offset.to(x).view(-1, *tail)

    def unnormalize(self, key: str, y: torch.Tensor) -> torch.Tensor:
        scale, offset = self._get(key, "scale"), self._get(key, "offset")
        return (y - offset.to(y)) / scale.to(y)

    def stats(self, key: str) -> dict[str, torch.Tensor]:
        return {f: self._get(key, f) for f in _FIELDS}

    @staticmethod
    def normalize_image(x: torch.Tensor) -> torch.Tensor:
        """[0, 1] -> [-1, 1] (fixed, not fitted)."""
        return x * 2.0 - 1.0

    @staticmethod
    def unnormalize_image(y: torch.Tensor) -> torch.Tensor:
        return (y + 1.0) * 0.5

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ):
        found: dict[str, dict[str, torch.Tensor]] = {}
        for name, value in state_dict.items():
            if not name.startswith(prefix):
                continue
            rest = name[len(prefix) :]
            if "." in rest or "__" not in rest:
                continue
            key, f = rest.rsplit("__", 1)
            if f in _FIELDS:
                found.setdefault(key, {})[f] = value
        for key, vals in found.items():
            if set(vals) == set(_FIELDS) and key not in self._keys:
                self._set(key, vals)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
