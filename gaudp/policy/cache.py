"""Per-frame cache of derived policy inputs (GauDP's dispatched grids, point clouds) for training.

The reconstructor is frozen and the clouds are a fixed function of depth and poses, so recomputing them
for every window (each frame appears in To windows, every epoch) is waste: on the cpu preset it made a
GauDP step ~8x and a DP3 step ~20x a DP step. Frames are keyed by a hash of the raw inputs that
determine the feature, so the cache works on any Dataset of window dicts and is exact.
"""

from __future__ import annotations

import hashlib

import torch
from torch.utils.data import Dataset

from gaudp.policy.policy import GRIDS, POINTS, PolicyBase
from gaudp.types import OBS_DEPTH, OBS_K, OBS_RGB, OBS_WORLD_FROM_CAM

_FRAME_KEYS = (OBS_RGB, OBS_DEPTH, OBS_K, OBS_WORLD_FROM_CAM)


def needs_cache(policy: PolicyBase) -> bool:
    return policy.cfg.uses_gaussians or policy.cfg.uses_points


class DerivedInputCache(Dataset):
    """Wraps a window dataset; items gain GRIDS (To, V, 14, H, W) or POINTS (To, P, c), stored as `dtype`.

    Point-cloud items (dp3, dense3d) drop their depth maps (only the clouds are used). Built once, in batches of frames.
    """

    def __init__(
        self,
        dataset: Dataset,
        policy: PolicyBase,
        batch_frames: int = 32,
        dtype=torch.float16,
        progress: bool = False,
    ) -> None:
        from tqdm.auto import tqdm

        self.dataset, self.dtype = dataset, dtype
        self.drop = (OBS_DEPTH,) if policy.cfg.uses_points else ()
        to = policy.cfg.n_obs_steps
        slot: dict[bytes, int] = {}
        pending: list[dict] = []
        self.frame_slots: list[list[int]] = []
        for i in tqdm(range(len(dataset)), desc="index frames", disable=not progress):
            item = dataset[i]
            ids = []
            for t in range(to):
                frame = {k: item[k][t] for k in _FRAME_KEYS if k in item}
                h = hashlib.blake2b(digest_size=16)
                for k in sorted(frame):
                    h.update(k.encode())
                    h.update(frame[k].contiguous().numpy().tobytes())
                key = h.digest()
                if key not in slot:
                    slot[key] = len(slot)
                    pending.append(frame)
                ids.append(slot[key])
            self.frame_slots.append(ids)
        dev = next(policy.parameters()).device
        feats = []
        with torch.no_grad():
            for s in tqdm(range(0, len(pending), batch_frames), desc="derive inputs", disable=not progress):
                chunk = pending[s : s + batch_frames]
                obs = {k: torch.stack([f[k] for f in chunk])[:, None].to(dev) for k in chunk[0]}  # To = 1
                out = policy.derived_inputs(obs)  # one frame per row (To = 1)
                ((name, value),) = out.items()
                self.key = name
                feats.append(value[:, 0].to("cpu", dtype))
        self.features = torch.cat(feats) if feats else torch.empty(0)
        self.num_frames = len(pending)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        item = {k: v for k, v in self.dataset[i].items() if k not in self.drop}
        item[self.key] = self.features[self.frame_slots[i]].float()
        return item

    def __getattr__(self, name: str):
        """Delegate the rest (e.g. WindowDataset.all_of for the normaliser) to the wrapped dataset."""
        inner = self.__dict__.get("dataset")
        if inner is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(inner, name)


__all__ = ["GRIDS", "POINTS", "DerivedInputCache", "needs_cache"]
