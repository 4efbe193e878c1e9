"""Robustness perturbations on a real rendered env: seeded, visible, and distractors stay off task objects."""

from __future__ import annotations

import numpy as np
import pytest

from gaudp.evaluate import make_perturbation
from gaudp.evaluate.robustness import JITTER_DEG, JITTER_M, _footprints

TASK = "LiftBarrier-rf"
CAM = "head_camera_agent0"


@pytest.fixture(scope="module")
def env():
    from gaudp.sim import make_env

    e = make_env(TASK, profile="fast", render=True)
    yield e
    e.close()


def _frame(env, seed, names):
    from gaudp.sim import get_observation

    env.reset(seed=seed)
    info = make_perturbation(names)(env, seed) if names else {}
    return get_observation(env, depth=False), info


@pytest.mark.slow
def test_lighting_seeded_and_visible(env) -> None:
    clean, _ = _frame(env, 1000, [])
    a, ia = _frame(env, 1000, ["lighting"])
    b, _ = _frame(env, 1000, ["lighting"])
    c, ic = _frame(env, 1001, ["lighting"])
    img = lambda f: f["cameras"][CAM]["rgb"].astype(np.int16)  # noqa: E731
    assert np.array_equal(img(a), img(b)) and ia["lighting"]["light_scale"] != ic["lighting"]["light_scale"]
    assert np.abs(img(a) - img(clean)).mean() > 2.0
    assert np.abs(img(c) - img(a)).mean() > 0.5


def test_camera_jitter_moves_reported_pose(env) -> None:
    from gaudp.sim import get_cameras

    env.reset(seed=1000)
    base = {n: c.world_from_cam.copy() for n, c in get_cameras(env).items()}
    f, info = _frame(env, 1002, ["camera-jitter"])
    for name, T0 in base.items():
        T = np.asarray(f["cameras"][name]["world_from_cam"])
        if "global" in name:
            np.testing.assert_allclose(T, T0, atol=1e-6)
            continue
        dp = np.abs(T[:3, 3] - T0[:3, 3])
        assert 0 < dp.max() <= JITTER_M + 1e-5
        cosang = (np.trace(T0[:3, :3].T @ T[:3, :3]) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cosang, -1, 1))) <= JITTER_DEG + 1e-3
    assert set(info["camera-jitter"]["camera_jitter"]) == {n for n in base if "global" not in n}


@pytest.mark.slow
def test_distractors_off_task_objects(env) -> None:
    from gaudp.evaluate import HoldSource, RolloutConfig, rollout

    clean, _ = _frame(env, 1003, [])
    f, info = _frame(env, 1003, ["distractors"])
    xy = np.asarray(info["distractors"]["distractors_xy"])
    assert len(xy) >= 3
    for lo, hi in _footprints(env.unwrapped):
        assert not np.any(np.all((xy > lo) & (xy < hi), axis=1))
    assert any(
        np.abs(f["cameras"][c]["rgb"].astype(int) - clean["cameras"][c]["rgb"]).sum() > 0
        for c in f["cameras"]
    )
    # holding still for a while, the barrier does not move: nothing was placed into it
    u = env.unwrapped
    rec = rollout(
        env,
        HoldSource(),
        1003,
        RolloutConfig(max_steps=15, record_frames=False),
        make_perturbation(["distractors"]),
    )
    assert not rec.success
    p0 = np.asarray(u.object_pose("barrier").p)
    env.reset(seed=1003)
    p_clean = np.asarray(u.object_pose("barrier").p)
    np.testing.assert_allclose(p0, p_clean, atol=2e-3)
