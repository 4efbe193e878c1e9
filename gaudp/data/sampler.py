"""Training windows over stored episodes: Diffusion Policy's index table with edge-replication padding.

For an episode of length L every window start s in [-pad_before, L - H + pad_after] yields H frames;
frames before the start or after the end repeat the first or last real frame (not zeros), so the
policy sees "the robot was standing still" instead of garbage. With pad_before = To - 1 and
pad_after = H - To (the defaults), each episode yields exactly L windows. The observation part of a
window is its first To frames; the action part is all H frames (Diffusion Policy's convention).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from gaudp.data.store import EpisodeStore
from gaudp.errors import BadInputError
from gaudp.types import ACTION, OBS_DEPTH, OBS_K, OBS_RGB, OBS_STATE, OBS_WORLD_FROM_CAM

OPTIONAL_KEYS = (OBS_DEPTH, OBS_K, OBS_WORLD_FROM_CAM)


def window_index(lengths: Sequence[int], horizon: int, pad_before: int, pad_after: int) -> np.ndarray:
    """Index table (N, 4) int64 rows: episode, window start (may be negative), first real frame, last+1.

    Matches Diffusion Policy's `create_indices`: starts run from -pad_before to L - H + pad_after.
    """
    pad_before = min(max(pad_before, 0), horizon - 1)
    pad_after = min(max(pad_after, 0), horizon - 1)
    rows = []
    for e, L in enumerate(lengths):
        for s in range(-pad_before, L - horizon + pad_after + 1):
            rows.append((e, s, max(s, 0), min(s + horizon, L)))
    return np.asarray(rows, dtype=np.int64).reshape(-1, 4)


def padded_take(arr: np.ndarray, start: int, horizon: int) -> np.ndarray:
    """arr[start:start+horizon] along axis 0 with out-of-range frames replaced by the nearest edge frame."""
    idx = np.clip(np.arange(start, start + horizon), 0, len(arr) - 1)
    return arr[idx]


def split_episodes(
    n: int, val_ratio: float = 0.0, max_train: int | None = None, seed: int = 0
) -> tuple[list[int], list[int]]:
    """Seeded train/val episode split (DP's rule: at least one val episode if the ratio > 0, never all)."""
    if n < 1:
        raise BadInputError(f"split_episodes: need at least one episode, got {n}")
    rng = np.random.default_rng(seed)
    n_val = min(max(1, round(n * val_ratio)), n - 1) if val_ratio > 0 and n > 1 else 0
    perm = rng.permutation(n)
    val = sorted(perm[:n_val].tolist())
    train = sorted(perm[n_val:].tolist())
    if max_train is not None and len(train) > max_train:
        train = sorted(rng.choice(train, size=max_train, replace=False).tolist())
    return train, val


class WindowDataset(torch.utils.data.Dataset):
    """Windows of (To obs frames, H actions) from an episode store, as the batch dict of gaudp.types.

    Item shapes (a DataLoader adds B): OBS_RGB (To, V, 3, h, w) float32 in [0, 1]; OBS_STATE (To, A*8);
    ACTION (H, A*8); on request OBS_DEPTH (To, V, h, w) metres, OBS_K (To, V, 3, 3) at the output
    image size, OBS_WORLD_FROM_CAM (To, V, 4, 4). V are the agent cameras in agent order unless
    `cameras` says otherwise. `image_size` (h, w) resizes at load time (INTER_AREA for RGB, nearest
    for depth) and rescales K to match. Episodes are decoded once into memory as uint8.
    """

    def __init__(
        self,
        store: EpisodeStore | str,
        obs_steps: int,
        horizon: int,
        *,
        episodes: Sequence[int] | None = None,
        cameras: Sequence[str] | None = None,
        image_size: tuple[int, int] | None = None,
        extra_keys: Sequence[str] = (),
        pad_before: int | None = None,
        pad_after: int | None = None,
    ):
        if isinstance(store, (str, bytes)) or hasattr(store, "__fspath__"):
            store = EpisodeStore.open(store)
        if obs_steps < 1 or horizon < obs_steps:
            raise BadInputError(
                f"WindowDataset: need 1 <= obs_steps <= horizon, got To={obs_steps}, H={horizon}"
            )
        bad = [k for k in extra_keys if k not in OPTIONAL_KEYS]
        if bad:
            raise BadInputError(f"WindowDataset.extra_keys: unknown {bad}; valid: {list(OPTIONAL_KEYS)}")
        self.store = store
        self.obs_steps, self.horizon = obs_steps, horizon
        self.cameras = list(cameras) if cameras is not None else list(store.spec.agent_cameras)
        unknown = [c for c in self.cameras if c not in store.spec.cameras]
        if unknown:
            raise BadInputError(
                f"WindowDataset.cameras: {unknown} not in store cameras {list(store.spec.cameras)}"
            )
        self.episodes = list(range(len(store))) if episodes is None else list(episodes)
        if not self.episodes:
            raise BadInputError(f"{store.path}: no episodes to sample from")
        self.image_size = image_size
        self.extra_keys = tuple(extra_keys)
        self._data = [self._load(i) for i in self.episodes]
        lengths = [len(d[ACTION]) for d in self._data]
        pb = obs_steps - 1 if pad_before is None else pad_before
        pa = horizon - obs_steps if pad_after is None else pad_after
        self.index = window_index(lengths, horizon, pb, pa)

    def _load(self, ep: int) -> dict[str, np.ndarray]:
        import cv2

        s = self.store
        out = {
            OBS_STATE: s.read_array(ep, "state").astype(np.float32),
            ACTION: s.read_array(ep, "action").astype(np.float32),
        }
        rgbs, depths, Ks, poses = [], [], [], []
        for cam in self.cameras:
            rgb = s.read_array(ep, f"rgb/{cam}")  # (T, H, W, 3)
            K = s.read_array(ep, f"K/{cam}").astype(np.float32)
            depth = s.read_array(ep, f"depth/{cam}") if OBS_DEPTH in self.extra_keys else None
            if self.image_size is not None and tuple(self.image_size) != rgb.shape[1:3]:
                h, w = self.image_size
                sy, sx = h / rgb.shape[1], w / rgb.shape[2]
                rgb = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA) for f in rgb])
                if depth is not None:
                    depth = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_NEAREST) for f in depth])
                K = K.copy()
                K[:, 0, :] *= sx
                K[:, 1, :] *= sy
            rgbs.append(rgb)
            Ks.append(K)
            if depth is not None:
                depths.append(depth.astype(np.float32))
            if OBS_WORLD_FROM_CAM in self.extra_keys:
                poses.append(s.read_array(ep, f"world_from_cam/{cam}").astype(np.float32))
        out[OBS_RGB] = np.ascontiguousarray(
            np.stack(rgbs, 1).transpose(0, 1, 4, 2, 3)
        )  # (T, V, 3, h, w) uint8
        if OBS_K in self.extra_keys:
            out[OBS_K] = np.stack(Ks, 1)
        if depths:
            out[OBS_DEPTH] = np.stack(depths, 1)
        if poses:
            out[OBS_WORLD_FROM_CAM] = np.stack(poses, 1)
        return out

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        e, start, _, _ = (int(x) for x in self.index[i])
        d = self._data[e]
        item = {ACTION: torch.from_numpy(padded_take(d[ACTION], start, self.horizon))}
        for key in (OBS_RGB, OBS_STATE, *self.extra_keys):
            item[key] = torch.from_numpy(padded_take(d[key], start, self.obs_steps))
        item[OBS_RGB] = item[OBS_RGB].float().div_(255.0)
        return item

    def all_of(self, key: str) -> np.ndarray:
        """Every frame of `key` across the dataset's episodes (what the normalizer is fitted on)."""
        return np.concatenate([d[key] for d in self._data], 0)
