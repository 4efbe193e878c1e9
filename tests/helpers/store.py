"""Small real episode stores (random pixels, the real zarr layout) and episodes that fit a given StoreSpec."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _head_camera_store(path: Path, task: str, arms: int, h: int, w: int):
    """The store both synthetic builders write into: one h x w head camera per arm; returns (store, cams, K)."""
    from gaudp.data import EpisodeStore, StoreSpec

    cams = [f"head_camera_agent{i}" for i in range(arms)]
    spec = StoreSpec(task, "fast", arms, {c: (h, w) for c in cams}, cams)
    K = np.array([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]], np.float32)
    return EpisodeStore.create_or_open(path, spec), cams, K


def _random_views(rng, cams, K, T: int, h: int, w: int) -> dict:
    """Random pixels and depths (drawn from `rng` in that order), fixed intrinsics and identity poses."""
    return {
        "rgb": {c: rng.integers(0, 255, (T, h, w, 3), dtype=np.uint8) for c in cams},
        "depth": {c: rng.uniform(0.5, 1.5, (T, h, w)).astype(np.float32) for c in cams},
        "K": {c: np.repeat(K[None], T, 0) for c in cams},
        "world_from_cam": {c: np.repeat(np.eye(4, dtype=np.float32)[None], T, 0) for c in cams},
    }


def synthetic_store(
    path: Path,
    task: str = "LiftBarrier-rf",
    arms: int = 2,
    T: int = 12,
    h: int = 32,
    w: int = 40,
    episodes: int = 2,
    seed: int = 0,
):
    """A small real episode store (random pixels, real zarr layout) for training and CLI tests."""
    from gaudp.data import Episode

    store, cams, K = _head_camera_store(path, task, arms, h, w)
    rng = np.random.default_rng(seed)
    for s in range(episodes):
        store.write_episode(
            Episode(
                seed=s,
                success=True,
                **_random_views(rng, cams, K, T, h, w),
                qpos=rng.normal(size=(T, arms, 9)).astype(np.float32),
                state=rng.normal(size=(T, arms * 8)).astype(np.float32),
                action=rng.normal(size=(T, arms * 8)).astype(np.float32),
            )
        )
    return store


def spec_episode(spec, seed: int, T: int = 4):
    """An Episode of T steps with every camera and arm of `spec`: random pixels, depths and actions (seeded),
    identity intrinsics and poses, zero joints and state."""
    from gaudp.data import Episode

    A, rng = spec.num_arms, np.random.default_rng(seed)
    return Episode(
        seed=seed,
        success=True,
        rgb={c: rng.integers(0, 255, (T, h, w, 3), dtype=np.uint8) for c, (h, w) in spec.cameras.items()},
        depth={c: rng.uniform(0.5, 1, (T, h, w)).astype(np.float32) for c, (h, w) in spec.cameras.items()},
        K={c: np.tile(np.eye(3, dtype=np.float32), (T, 1, 1)) for c in spec.cameras},
        world_from_cam={c: np.tile(np.eye(4, dtype=np.float32), (T, 1, 1)) for c in spec.cameras},
        qpos=np.zeros((T, A, 9), np.float32),
        state=np.zeros((T, A * 8), np.float32),
        action=rng.normal(size=(T, A * 8)).astype(np.float32),
    )


def smooth_store(
    path: Path,
    task: str = "LiftBarrier-rf",
    arms: int = 2,
    T: int = 16,
    h: int = 32,
    w: int = 40,
    episodes: int = 3,
    seed: int = 0,
):
    """A small real store whose actions can be learned: each episode's state follows slow sinusoids and its
    action at t is the state at t + 1, so the action window is a function of the state history (what a
    policy trained on it can fit), while pixels, depths and poses are random as in `synthetic_store`."""
    from gaudp.data import Episode

    store, cams, K = _head_camera_store(path, task, arms, h, w)
    rng = np.random.default_rng(seed)
    d = arms * 8
    for s in range(episodes):
        phase, freq = rng.uniform(0, 2 * np.pi, d), rng.uniform(0.1, 0.3, d)
        traj = np.sin(np.arange(T + 1)[:, None] * freq + phase).astype(np.float32)  # (T + 1, A*8)
        store.write_episode(
            Episode(
                seed=s,
                success=True,
                **_random_views(rng, cams, K, T, h, w),
                qpos=np.zeros((T, arms, 9), np.float32),
                state=traj[:T].copy(),
                action=traj[1:].copy(),
            )
        )
    return store
