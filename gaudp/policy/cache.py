"""Per-frame cache of derived policy inputs (GauDP's dispatched grids, point clouds) for training.

The reconstructor is frozen and the clouds are a fixed function of depth and poses, so recomputing them
for every window (each frame appears in To windows, every epoch) is waste: on the cpu preset it made a
GauDP step ~8x and a DP3 step ~20x a DP step. Frames are keyed by a hash of the raw inputs that
determine the feature, so the cache works on any Dataset of window dicts and is exact.

With `cache_file` the features live on disk beside the run: written there as they are derived and read
back through a memory map, so they are page cache the kernel can drop and re-read, not process memory
(ThreeRobotsStackCube-rf's grids are 6.7 GB at float16; two such trainings would not fit a 23 GB machine's
RAM), and a resumed training skips the derivation (minutes for GauDP on the cpu preset). `cache_file` (.pt)
holds the frame keys, the feature name, shape and dtype; the raw features are in the .bin beside it.
The pair is used only when every frame's key is in it, the .bin has exactly the recorded size, and the
policy, run on a few of the frames now, gives back the stored features (a changed reconstructor or
dispatch setting fails that check and both files are rebuilt). Under DDP only rank 0 keeps the files; the
other ranks derive their features into memory.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable
from pathlib import Path

import torch
from torch.utils.data import Dataset

from gaudp.io import atomic_path, stale_temp_files
from gaudp.policy.policy import GRIDS, POINTS, PolicyBase
from gaudp.types import OBS_DEPTH, OBS_K, OBS_RGB, OBS_WORLD_FROM_CAM

_FRAME_KEYS = (OBS_RGB, OBS_DEPTH, OBS_K, OBS_WORLD_FROM_CAM)
CACHE_FILE = "derived_inputs.pt"  # beside a run's checkpoints; not part of any export
_CHECK_FRAMES = 2  # frames re-derived (evenly spaced) to check a cache file against the policy as it is now


def needs_cache(policy: PolicyBase) -> bool:
    return policy.cfg.uses_gaussians or policy.cfg.uses_points


class DerivedInputCache(Dataset):
    """Wraps a window dataset; items gain GRIDS (To, V, 14, H, W) or POINTS (To, P, c), stored as `dtype`.

    Point-cloud items (dp3, dense3d) drop their depth maps (only the clouds are used). Built once, in batches
    of frames; with `cache_file`, read from that file when it holds every frame and passes the check of
    re-derived frames, else derived and written there.
    """

    def __init__(
        self,
        dataset: Dataset,
        policy: PolicyBase,
        batch_frames: int = 32,
        dtype=torch.float16,
        progress: bool = False,
        cache_file: str | Path | None = None,
    ) -> None:
        from tqdm.auto import tqdm

        self.dataset, self.dtype = dataset, dtype
        self.drop = (OBS_DEPTH,) if policy.cfg.uses_points else ()
        to = policy.cfg.n_obs_steps
        slot: dict[bytes, int] = {}
        refs: list[tuple[int, int]] = []  # (window, step) of each distinct frame, fetched again to derive
        self.frame_slots: list[list[int]] = []
        for i in tqdm(range(len(dataset)), desc="index frames", disable=not progress):
            item = dataset[i]
            ids = []
            for t in range(to):
                frame = _frame(item, t)
                h = hashlib.blake2b(digest_size=16)
                for k in sorted(frame):
                    h.update(k.encode())
                    h.update(frame[k].contiguous().numpy().tobytes())
                key = h.digest()
                if key not in slot:
                    slot[key] = len(slot)
                    refs.append((i, t))
                ids.append(slot[key])
            self.frame_slots.append(ids)
        keys, pending = list(slot), _Frames(dataset, refs)
        stored = _load_cache_file(cache_file, keys, pending, policy, batch_frames, dtype)
        if stored is not None:
            self.key, self.features = stored
        elif cache_file is not None and keys:
            self.key, self.features = _derive_to_file(
                cache_file, keys, policy, pending, batch_frames, dtype, progress
            )
        else:
            self.key, self.features = _derive(policy, pending, batch_frames, dtype, progress)
        self.num_frames = len(refs)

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


def _frame(item: dict, t: int) -> dict[str, torch.Tensor]:
    return {k: item[k][t] for k in _FRAME_KEYS if k in item}


class _Frames:
    """The distinct frames, read back from the dataset a batch at a time: holding them all (each a view that
    keeps its whole window alive) would cost more memory than the features themselves."""

    def __init__(self, dataset: Dataset, refs: list[tuple[int, int]]) -> None:
        self.dataset, self.refs = dataset, refs

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, which: slice) -> list[dict[str, torch.Tensor]]:
        items: dict[int, dict] = {}
        out = []
        for i, t in self.refs[which]:
            if i not in items:
                items[i] = self.dataset[i]
            out.append(_frame(items[i], t))
        return out

    def subset(self, picks: list[int]) -> _Frames:
        return _Frames(self.dataset, [self.refs[i] for i in picks])


def _derive(
    policy: PolicyBase,
    frames: _Frames,
    batch_frames: int,
    dtype,
    progress: bool = False,
    allocate: Callable[[tuple[int, ...]], torch.Tensor] | None = None,
) -> tuple[str, torch.Tensor]:
    """(feature name, features (F, ...)) for the frames, one policy call per batch, filled into
    allocate(shape) (default: memory; a cat of the chunks would hold every feature twice at its peak)."""
    from tqdm.auto import tqdm

    allocate = allocate or (lambda shape: torch.empty(shape, dtype=dtype))
    dev = next(policy.parameters()).device
    name, feats = GRIDS, torch.empty(0)
    with torch.no_grad():
        for s in tqdm(range(0, len(frames), batch_frames), desc="derive inputs", disable=not progress):
            chunk = frames[s : s + batch_frames]
            obs = {k: torch.stack([f[k] for f in chunk])[:, None].to(dev) for k in chunk[0]}  # To = 1
            ((name, value),) = policy.derived_inputs(obs).items()  # one frame per row (To = 1)
            if s == 0:
                feats = allocate((len(frames), *value.shape[2:]))
            feats[s : s + len(chunk)] = value[:, 0].to("cpu", dtype)
    return name, feats


def _data_file(path: str | Path) -> Path:
    return Path(path).with_suffix(".bin")


def _mapped(path: Path, shape: tuple[int, ...], dtype, shared: bool) -> torch.Tensor:
    """The raw file as a (shape) tensor through a memory map: MAP_SHARED when shared (writes go to the file),
    else MAP_PRIVATE (pages still read from the file and droppable; a write copies its page, the file stays)."""
    n = math.prod(shape)
    return torch.from_file(str(path), shared=shared, size=n, dtype=dtype).view(shape)


def _derive_to_file(
    path: str | Path,
    keys: list[bytes],
    policy: PolicyBase,
    frames: _Frames,
    batch_frames: int,
    dtype,
    progress,
) -> tuple[str, torch.Tensor]:
    """Derive straight into the .bin (a shared map of a temp file, renamed when full), then write the .pt
    that describes it. The old .pt is removed first, so a kill mid-way leaves no .pt describing a .bin it
    does not match."""
    path = Path(path)
    data = _data_file(path)
    for f in [path, data, *stale_temp_files(path), *stale_temp_files(data)]:  # no two .bin on disk at once
        f.unlink(missing_ok=True)

    def reserve_and_map(tmp: Path, shape: tuple[int, ...]) -> torch.Tensor:
        # blocks reserved up front: a full disk is an OSError here, not a SIGBUS while writing through the map
        with open(tmp, "r+b") as f:
            os.posix_fallocate(f.fileno(), 0, math.prod(shape) * dtype.itemsize)
        return _mapped(tmp, shape, dtype, shared=True)

    with atomic_path(data) as tmp:
        name, feats = _derive(
            policy, frames, batch_frames, dtype, progress, lambda shape: reserve_and_map(tmp, shape)
        )
    shape = tuple(feats.shape)
    del feats  # the writable map of the temp file; training reads a private map of the finished one
    feats = _mapped(data, shape, dtype, shared=False)
    digests = torch.frombuffer(bytearray(b"".join(keys)), dtype=torch.uint8).view(len(keys), -1)
    with atomic_path(path) as tmp:
        torch.save({"keys": digests, "name": name, "shape": list(feats.shape), "dtype": str(dtype)}, tmp)
    return name, feats


def _load_cache_file(
    path: str | Path | None,
    keys: list[bytes],
    frames: _Frames,
    policy: PolicyBase,
    batch_frames: int,
    dtype,
) -> tuple[str, torch.Tensor] | None:
    """The stored (name, features) in `keys`' order, or None when absent, unreadable or stale."""
    if path is None or not Path(path).is_file() or not keys:
        return None
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        shape = tuple(int(v) for v in blob["shape"])
        data = _data_file(path)
        if blob["dtype"] != str(dtype) or data.stat().st_size != math.prod(shape) * dtype.itemsize:
            return None  # another dtype, or a .bin that is not the one described
        stored = [bytes(k) for k in blob["keys"].numpy()]
        features = _mapped(data, shape, dtype, shared=False)  # its size is checked above
        if stored != keys:  # other frames, or the same in another order: gather (a copy in memory)
            row = {k: i for i, k in enumerate(stored)}
            features = features[[row[k] for k in keys]]
    except Exception:  # noqa: BLE001 - torn, foreign or missing frames: derive again and overwrite
        return None
    picks = sorted({int(i) for i in torch.linspace(0, len(keys) - 1, _CHECK_FRAMES).round()})
    name, now = _derive(policy, frames.subset(picks), batch_frames, dtype)
    if name != blob["name"] or now.shape[1:] != features.shape[1:]:
        return None
    # relative: two of the stored format's quanta (float16), or float32's batching noise; absolute: near zero
    rtol = max(2 * torch.finfo(dtype).eps, 1e-4)
    if not torch.allclose(now.float(), features[picks].float(), rtol=rtol, atol=1e-5):
        return None
    return name, features


def remove_cache_files(run_dir: str | Path) -> None:
    """A run's cache files (.pt and .bin) and any temp file a killed save left beside them."""
    path = Path(run_dir) / CACHE_FILE
    data = _data_file(path)
    for f in [path, data, *stale_temp_files(path), *stale_temp_files(data)]:
        f.unlink(missing_ok=True)


__all__ = ["CACHE_FILE", "GRIDS", "POINTS", "DerivedInputCache", "needs_cache", "remove_cache_files"]
