"""Per-task checks of the six RoboFactory envs (fast profile; one env per task for the whole module)."""

from __future__ import annotations

import numpy as np
import pytest

import gaudp.sim as S
from gaudp.errors import BadInputError
from gaudp.sim.observe import DEPTH_QUANTUM_M

TASK_IDS = list(S.TASKS)
_ENVS: dict = {}


@pytest.fixture(scope="module")
def envs():
    yield _ENVS
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


def get_env(envs, task_id):
    if task_id not in envs:
        envs[task_id] = S.make_env(task_id, profile="fast", render=True, seed=0)
    return envs[task_id]


def layout(env) -> np.ndarray:
    u = env.unwrapped
    return np.concatenate([np.r_[u.object_pose(k).p, u.object_pose(k).q] for k in sorted(u.objects)])


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_seed_reproduces_layout(envs, task_id):
    env = get_env(envs, task_id)
    env.reset(seed=11)
    a = layout(env)
    env.reset(seed=12)
    b = layout(env)
    env.reset(seed=11)
    c = layout(env)
    np.testing.assert_array_equal(a, c)
    assert np.abs(a - b).max() > 1e-3, "different seeds gave the same layout"


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_success_false_at_reset_true_when_solved(envs, task_id):
    env = get_env(envs, task_id)
    u = env.unwrapped
    for seed in (0, 1):
        env.reset(seed=seed)
        assert not bool(u.evaluate()["success"][0])
        info = S.set_solved(env)
        assert bool(info["success"][0]), {k: bool(v[0]) for k, v in info.items()}
        for key, value in info.items():
            if key.startswith("is_") and key.endswith("_grasped"):
                assert not bool(value[0]), key
    if "Stack" in task_id or task_id == "PlaceFood-rf":
        # objects resting in a solved configuration stay solved under physics with the arms holding still
        hold = {f"panda-{i}": np.r_[np.asarray(a.qpos[:7]), 1.0] for i, a in enumerate(S.TASKS[task_id].arms)}
        for _ in range(10):
            env.step(hold)
        assert bool(u.evaluate()["success"][0])


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_arms_and_actions(envs, task_id):
    spec = S.TASKS[task_id]
    env = get_env(envs, task_id)
    env.reset(seed=0)
    assert sorted(env.action_space.keys()) == sorted(spec.agent_names)
    q = S.get_qpos(env)
    assert q.shape == (spec.num_arms, 9)
    np.testing.assert_allclose(q, np.array([a.qpos for a in spec.arms]), atol=1e-5)
    for i, arm in enumerate(spec.arms):
        base = env.unwrapped.agent.agents[i].robot.pose.p[0].numpy()
        np.testing.assert_allclose(base, arm.p, atol=1e-6)


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_grasp_and_target_frames(envs, task_id):
    env = get_env(envs, task_id)
    u = env.unwrapped
    env.reset(seed=3)
    assert u.grasp_names()
    for name in u.grasp_names():
        g = u.grasp_pose(name)
        R = g.to_transformation_matrix()[:3, :3]
        assert R[:, 2] @ np.array([0, 0, -1.0]) > 0.99, f"{name}: approach must point down"
        assert abs(R[2, 1]) < 1e-3, f"{name}: closing axis must be horizontal"
        arm = u.grasp_arm(name)
        assert R[:, 1] @ u.tcp_pose(arm).to_transformation_matrix()[:3, 1] >= 0, (
            "closing sign not aligned with arm"
        )
        assert np.linalg.norm(g.p - u.object_pose(u.grasp_object(name)).p) < 0.3
    for name in u.target_names():
        assert np.all(np.isfinite(u.target_pose(name).p))
    with pytest.raises(BadInputError, match="valid"):
        u.grasp_pose("no-such-grasp")


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_camera_intrinsics_match_fov(envs, task_id):
    env = get_env(envs, task_id)
    spec = S.TASKS[task_id]
    cams = S.get_cameras(env)
    assert list(cams) == list(spec.camera_names)
    for c in spec.cameras:
        cam = cams[c.uid]
        f = (cam.height / 2) / np.tan(c.fovy / 2)
        np.testing.assert_allclose(
            cam.K, [[f, 0, cam.width / 2], [0, f, cam.height / 2], [0, 0, 1]], atol=1e-3
        )
        R = cam.world_from_cam[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)


def _ray_plane_depth(cam, z_plane: float) -> np.ndarray:
    """Expected depth (H, W) of the plane z = z_plane through each pixel centre (inf where it is missed)."""
    H, W = cam.height, cam.width
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(cam.K).T  # camera frame, z = 1
    R, t = cam.world_from_cam[:3, :3], cam.world_from_cam[:3, 3]
    dz = rays @ R[2]  # world z change per unit camera depth
    with np.errstate(divide="ignore"):
        d = (z_plane - t[2]) / dz
    d[(dz >= 0) | (d <= 0)] = np.inf
    return d


# a known horizontal top face per task: (object, face height above the object's origin, inscribed radius)
TOP_FACES = {
    "LiftBarrier-rf": ("barrier", 0.089, 0.014),
    "PlaceFood-rf": ("meat", 0.015, 0.024),
    "TwoRobotsStackCube-rf": ("cubeA", 0.02, 0.019),
    "CameraAlignment-rf": ("camera", 0.09, 0.035),
    "ThreeRobotsStackCube-rf": ("cubeC", 0.02, 0.019),
    "TakePhoto-rf": ("camera", 0.09, 0.035),
}


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_depth_matches_known_geometry(envs, task_id):
    env = get_env(envs, task_id)
    env.reset(seed=0)
    obs = S.get_observation(env)
    cams = S.get_cameras(env)
    obj, dz, half = TOP_FACES[task_id]
    center = env.unwrapped.object_pose(obj).p + np.array([0, 0, dz])
    hits = 0
    for name, o in obs["cameras"].items():
        depth, cam = o["depth"], cams[name]
        assert o["rgb"].dtype == np.uint8 and o["rgb"].shape == (cam.height, cam.width, 3)
        assert depth.dtype == np.float32 and depth.shape == (cam.height, cam.width)
        # the table top (z = 0) fills much of every view: where it is visible, depth matches to its own
        # quantum (the renderer's depth is integer millimetres)
        table = _ray_plane_depth(cam, 0.0)
        close = np.abs(depth - table) <= DEPTH_QUANTUM_M
        assert close.mean() > 0.2, f"{name}: only {close.mean():.0%} of pixels match the table plane"
        # the known object's top face: project its centre, compare with the exact ray/plane depth
        uv, z = cam.project(center[None])
        px, py = int(uv[0, 0]), int(uv[0, 1])
        if not (0 <= px < cam.width and 0 <= py < cam.height and z[0] > 0):
            continue
        expect = _ray_plane_depth(cam, center[2])[py, px]
        hit = cam.world_from_cam[:3, :3] @ (np.linalg.inv(cam.K) @ [px + 0.5, py + 0.5, 1.0]) * expect
        hit = hit + cam.world_from_cam[:3, 3]
        if np.linalg.norm(hit[:2] - center[:2]) > half:
            continue  # pixel centre misses the face at this grazing angle / resolution
        if abs(depth[py, px] - expect) <= DEPTH_QUANTUM_M:
            hits += 1
    assert hits >= 1, f"no camera saw {obj}'s top face at its known depth"
