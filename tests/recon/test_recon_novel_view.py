"""The novel camera: the global camera orbited 30 degrees about the table's vertical axis, rendered by replaying
stored episodes in the simulator; a store the replay does not reproduce is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gaudp.recon.novel_view import GLOBAL_CAMERA, NOVEL_YAW_DEG, orbit_about_vertical
from gaudp.sim import TASKS


def _global_pose() -> np.ndarray:
    """LiftBarrier's global camera as OpenCV world_from_cam: at (0.539, 0.033, 0.742), looking along -x, 32 deg down."""
    pitch = math.radians(32.4)
    fwd = np.array([-math.cos(pitch), 0.0, -math.sin(pitch)])
    right = np.array([0.0, 1.0, 0.0])
    down = np.cross(fwd, right)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, fwd, [0.539, 0.033, 0.742]
    return T


def _turn_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Signed azimuth from a to b (degrees, in (-180, 180]) of two vectors' horizontal parts."""
    d = math.degrees(math.atan2(b[1], b[0]) - math.atan2(a[1], a[0]))
    return (d + 180.0) % 360.0 - 180.0


def test_orbit_turns_about_the_vertical_axis_keeping_height_distance_and_pitch():
    g = _global_pose()
    n = orbit_about_vertical(g)
    c0, c1 = g[:3, 3], n[:3, 3]
    assert c1[2] == pytest.approx(c0[2])
    assert np.hypot(*c1[:2]) == pytest.approx(np.hypot(*c0[:2]))
    assert _turn_deg(c0, c1) == pytest.approx(NOVEL_YAW_DEG)
    f0, f1 = g[:3, 2], n[:3, 2]  # optical axes
    assert f1[2] == pytest.approx(f0[2])  # same pitch
    assert _turn_deg(f0, f1) == pytest.approx(NOVEL_YAW_DEG)
    assert np.allclose(n[:3, :3] @ n[:3, :3].T, np.eye(3))
    assert np.linalg.norm(c1 - c0) > 0.25  # metres: well away from the camera every episode renders


def _record(path, seed: int, steps: int = 4, tamper: bool = False):
    """A real LiftBarrier store of one short episode: the arms move away from home, every camera rendered
    before each action. `tamper` stores other actions than the ones that made the pictures."""
    from gaudp.data.store import Episode, EpisodeStore
    from gaudp.experts.collect import store_spec
    from gaudp.sim import get_observation, get_qpos, make_env

    env = make_env("LiftBarrier-rf", "fast", render=True, seed=seed)
    uids = list(env.unwrapped.agent.agents_dict)
    home = get_qpos(env)
    frames, qpos, actions = [], [], []
    for t in range(steps):
        frames.append(get_observation(env)["cameras"])
        qpos.append(get_qpos(env))
        a = np.stack([np.r_[home[i, :7] + 0.08 * (t + 1), 1.0] for i in range(len(uids))]).astype(np.float32)
        env.step({u: a[i] for i, u in enumerate(uids)})
        actions.append(a.reshape(-1) + (0.3 if tamper and t == 0 else 0.0))
    env.close()
    cams = list(frames[0])
    stack = lambda key, dt: {c: np.stack([f[c][key] for f in frames]).astype(dt) for c in cams}  # noqa: E731
    store = EpisodeStore.create_or_open(path, store_spec("LiftBarrier-rf", "fast"))
    store.write_episode(
        Episode(
            seed=seed,
            success=True,
            rgb=stack("rgb", np.uint8),
            depth=stack("depth", np.float32),
            K=stack("K", np.float32),
            world_from_cam=stack("world_from_cam", np.float32),
            qpos=np.stack(qpos),
            state=np.zeros((steps, 16), np.float32),
            action=np.stack(actions).astype(np.float32),
        )
    )
    return EpisodeStore.open(path)


@pytest.mark.slow
def test_replayed_episode_renders_the_novel_camera_and_compare_reports_it(tmp_path):
    from gaudp.config import preset
    from gaudp.errors import MismatchError
    from gaudp.recon.checkpoint import save_checkpoint
    from gaudp.recon.compare import compare
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel
    from gaudp.recon.novel_view import render_novel_views

    store = _record(tmp_path / "lb", seed=5000)
    novel = render_novel_views(store, {0: [0, 3]})
    rep = novel.info["replay"]
    assert rep["frames"] == 2 and rep["max_qpos_err_rad"] < 1e-5 and rep["max_agent_rgb_mean_abs_diff"] < 1.0
    stored_global = store.read_array(0, f"world_from_cam/{GLOBAL_CAMERA}")
    for t in (0, 3):
        f = novel.frames[(0, t)]
        assert np.allclose(f["world_from_cam"], orbit_about_vertical(stored_global[t]), atol=1e-4)
        assert (f["depth"] > 0).mean() > 0.5
        # another viewpoint, not the stored global picture
        seen = store.read_array(0, f"rgb/{GLOBAL_CAMERA}", slice(t, t + 1))[0].astype(float)
        assert np.abs(f["rgb"].astype(float) - seen).mean() > 5
        seen_depth = store.read_array(0, f"depth/{GLOBAL_CAMERA}", slice(t, t + 1))[0]
        both = (seen_depth > 0) & (f["depth"] > 0)
        assert np.abs(f["depth"] - seen_depth)[both].mean() > 0.05
    assert novel.info["min_distance_to_store_cameras_m"] > 0.25

    tampered = _record(tmp_path / "bad", seed=5001, tamper=True)
    with pytest.raises(MismatchError, match="does not reproduce the store"):
        render_novel_views(tampered, {0: [3]})

    cfg = preset(ReconConfig, "tiny")
    save_checkpoint(tmp_path / "a.ckpt", ReconModel(cfg), {"stage": "pretrain"})
    save_checkpoint(
        tmp_path / "b.ckpt",
        ReconModel(cfg),
        {"stage": "finetune", "trained_seeds": {"LiftBarrier-rf": list(range(50))}},
    )
    res = compare(
        tmp_path / "a.ckpt",
        tmp_path / "b.ckpt",
        store.path,
        tmp_path / "cmp",
        frames_per_episode=2,
        device="cpu",
        images=1,
    )
    assert res["novel_view"]["available"] and res["novel_view"]["yaw_deg"] == NOVEL_YAW_DEG
    assert res["episode_seeds"] == [5000]
    for name in ("a", "b"):
        assert all(np.isfinite(res["table"][name][f"psnr_{v}"]) for v in ("ref", "global", "novel"))
    assert (
        "Novel camera: head_camera_global orbited by 30 deg" in (tmp_path / "cmp" / "compare.md").read_text()
    )


@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_task_has_a_novel_camera_pose(task):
    """The novel camera is the global one turned about the world's vertical axis (look_at specs included)."""
    from gaudp.recon.novel_view import _novel_pose

    turned, base = _novel_pose(task, 30.0), _novel_pose(task, 0.0)
    assert np.isclose(turned.p[2], base.p[2]) and np.isclose(np.hypot(*turned.p[:2]), np.hypot(*base.p[:2]))
    angle = math.atan2(turned.p[1], turned.p[0]) - math.atan2(base.p[1], base.p[0])
    assert np.isclose((math.degrees(angle) + 180) % 360 - 180, 30.0, atol=1e-4)
