"""Window sampler (count, edge padding, keys and shapes) and the limits normalizer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from gaudp.data.normalizer import LimitsNormalizer
from gaudp.data.sampler import WindowDataset, padded_take, split_episodes, window_index
from gaudp.data.store import Episode, EpisodeStore, StoreSpec
from gaudp.errors import MismatchError
from gaudp.types import ACTION, OBS_DEPTH, OBS_K, OBS_RGB, OBS_STATE, OBS_WORLD_FROM_CAM

CAMS = {"cam0": (8, 10), "cam1": (8, 10), "glob": (6, 6)}


def ramp_episode(seed: int, T: int) -> Episode:
    """Every array encodes its frame index so padding is visible in the values."""
    t = np.arange(T, dtype=np.float32)
    return Episode(
        seed=seed,
        success=True,
        rgb={
            c: np.broadcast_to(
                (np.arange(T) * 10 + i).astype(np.uint8)[:, None, None, None], (T, h, w, 3)
            ).copy()
            for i, (c, (h, w)) in enumerate(CAMS.items())
        },
        depth={c: np.broadcast_to(t[:, None, None], (T, h, w)).copy() for c, (h, w) in CAMS.items()},
        K={
            c: np.tile(np.array([[5, 0, w / 2], [0, 5, h / 2], [0, 0, 1]], np.float32), (T, 1, 1))
            for c, (h, w) in CAMS.items()
        },
        world_from_cam={c: np.tile(np.eye(4, dtype=np.float32), (T, 1, 1)) for c in CAMS},
        qpos=np.zeros((T, 2, 9), np.float32),
        state=np.repeat(t[:, None], 16, 1) + 1000 * seed,
        action=np.repeat(t[:, None], 16, 1) + 1000 * seed + 0.5,
    )


def test_window_index_count_and_padding() -> None:
    H, To = 8, 3
    idx = window_index([10, 4], H, pad_before=To - 1, pad_after=H - To)
    assert len(idx) == 14  # L windows per episode with DP's default pads (Ta = H - To + 1)
    assert idx[0].tolist() == [0, -2, 0, 6] and idx[9].tolist() == [0, 7, 7, 10]
    idx_rf = window_index([10], H, pad_before=2, pad_after=7)  # RoboFactory: Ta = 8 -> L + 2
    assert len(idx_rf) == 12
    arr = np.arange(5)
    assert padded_take(arr, -2, 4).tolist() == [0, 0, 0, 1]
    assert padded_take(arr, 3, 4).tolist() == [3, 4, 4, 4]


def test_dataset_windows_shapes_and_edge_replication(tmp_path: Path) -> None:
    spec = StoreSpec("T", "fast", 2, CAMS, ["cam0", "cam1"])
    store = EpisodeStore.create_or_open(tmp_path / "s", spec)
    store.write_episode(ramp_episode(0, 10))
    store.write_episode(ramp_episode(1, 5))
    ds = WindowDataset(
        tmp_path / "s",
        obs_steps=3,
        horizon=8,
        extra_keys=(OBS_DEPTH, OBS_K, OBS_WORLD_FROM_CAM),
        image_size=(4, 5),
    )
    assert len(ds) == 15
    first = ds[0]
    assert first[OBS_RGB].shape == (3, 2, 3, 4, 5) and first[OBS_RGB].dtype == torch.float32
    assert first[OBS_STATE].shape == (3, 16) and first[ACTION].shape == (8, 16)
    assert first[OBS_DEPTH].shape == (3, 2, 4, 5) and first[OBS_K].shape == (3, 2, 3, 3)
    assert first[OBS_WORLD_FROM_CAM].shape == (3, 2, 4, 4)
    # start -2: obs frames 0,0,0 and actions 0,0,0,1,...,5
    assert first[OBS_STATE][:, 0].tolist() == [0, 0, 0]
    assert first[ACTION][:, 0].tolist() == [0.5, 0.5, 0.5, 1.5, 2.5, 3.5, 4.5, 5.5]
    assert torch.allclose(first[OBS_RGB][:, 1, 0, 0, 0], torch.tensor([1, 1, 1]) / 255.0)
    assert torch.allclose(first[OBS_K][0, 0], torch.tensor([[2.5, 0, 2.5], [0, 2.5, 2.0], [0, 0, 1]]))
    last = ds[9]  # last window of episode 0: start 7 -> actions 7, 8, 9, 9, 9, 9, 9, 9
    assert last[ACTION][:, 0].tolist() == [7.5, 8.5, 9.5, 9.5, 9.5, 9.5, 9.5, 9.5]
    assert last[OBS_STATE][:, 0].tolist() == [7, 8, 9]
    ep1 = ds[14]
    assert ep1[OBS_STATE][0, 0].item() == 1000 + 2 and ep1[ACTION][-1, 0].item() == 1004.5
    batch = next(
        iter(
            torch.utils.data.DataLoader(
                ds, batch_size=4, shuffle=True, generator=torch.Generator().manual_seed(0)
            )
        )
    )
    assert batch[OBS_RGB].shape == (4, 3, 2, 3, 4, 5)
    assert ds.all_of(ACTION).shape == (15, 16)


def test_split_episodes_seeded() -> None:
    tr, va = split_episodes(150, val_ratio=0.02, max_train=90, seed=0)
    assert len(va) == 3 and len(tr) == 90 and not set(tr) & set(va)
    assert split_episodes(150, 0.02, 90, seed=0) == (tr, va)
    assert split_episodes(1, 0.5) == ([0], [])


def test_normalizer_round_trip_constant_dims_and_state_dict() -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(200, 16, generator=g) * 3 + 1
    x[:, 7] = 1.0  # a gripper that never moved
    norm = LimitsNormalizer().fit({"action": x, "state": x[:, :8]})
    y = norm.normalize("action", x)
    assert y.min() >= -1 - 1e-6 and y.max() <= 1 + 1e-6
    assert torch.allclose(y[:, 0].min(), torch.tensor(-1.0)) and torch.allclose(
        y[:, 0].max(), torch.tensor(1.0)
    )
    assert torch.all(y[:, 7] == 0) and torch.isfinite(y).all()
    assert torch.allclose(norm.unnormalize("action", y), x, atol=1e-5)
    fresh = LimitsNormalizer()
    fresh.load_state_dict(norm.state_dict())
    assert fresh.keys() == ["action", "state"]
    assert torch.allclose(fresh.unnormalize("action", fresh.normalize("action", x)), x, atol=1e-5)
    holder = torch.nn.Module()
    holder.normalizer = LimitsNormalizer()
    holder.load_state_dict({f"normalizer.{k}": v for k, v in norm.state_dict().items()})
    assert torch.equal(holder.normalizer.stats("state")["max"], norm.stats("state")["max"])
    with pytest.raises(MismatchError):
        norm.normalize("nope", x)
    with pytest.raises(MismatchError):
        norm.normalize("state", x)


def test_normalizer_along_a_channel_dimension_equals_moving_it_last() -> None:
    g = torch.Generator().manual_seed(0)
    grids = torch.rand(2, 3, 2, 14, 6, 8, generator=g) * torch.linspace(0.1, 5.0, 14).view(14, 1, 1)
    norm = LimitsNormalizer().fit({"grid": grids.movedim(-3, -1)})
    moved = norm.normalize("grid", grids.movedim(-3, -1)).movedim(-1, -3)
    assert torch.equal(norm.normalize("grid", grids, dim=-3), moved)  # the same ops, element for element
    assert torch.equal(norm.normalize("grid", grids, dim=3), moved)
    with pytest.raises(MismatchError, match="grid"):
        norm.normalize("grid", grids, dim=-2)
