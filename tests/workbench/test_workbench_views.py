import numpy as np
import torch

from gaudp.evaluate.rollout import base_pose
from gaudp.types import Camera, Gaussians, intrinsics_from_fov
from tests.helpers.records import analytic_record, look_at
from workbench.app import kinematics, views
from workbench.app.depth_gaussians import gaussians_from_depth


def test_covariances_match_the_library_type():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4)).astype(np.float32)
    s = rng.uniform(0.001, 0.05, (50, 3)).astype(np.float32)
    g = Gaussians(
        torch.zeros(50, 3), torch.from_numpy(q), torch.from_numpy(s), torch.ones(50), torch.ones(50, 3)
    )
    np.testing.assert_allclose(views.covariances_np(q, s), g.covariances().numpy(), atol=1e-7)


def test_depth_gaussians_reproject_onto_their_pixels():
    W, H = 16, 12
    cam = Camera(intrinsics_from_fov(1.2, W, H), look_at((0.3, -0.4, 0.5), (0, 0, 0)), W, H)
    depth = np.random.default_rng(1).uniform(0.4, 1.5, (H, W)).astype(np.float32)
    depth[0, 0] = 0  # no hit
    rgb = np.random.default_rng(2).integers(0, 255, (H, W, 3), dtype=np.uint8)
    g = gaussians_from_depth(rgb, depth, cam)
    uv, z = cam.project(g["means"].reshape(-1, 3).astype(np.float64))
    ys, xs = np.mgrid[0:H, 0:W]
    np.testing.assert_allclose(uv, np.stack([xs + 0.5, ys + 0.5], -1).reshape(-1, 2), atol=1e-3)
    np.testing.assert_allclose(z.reshape(H, W)[depth > 0], depth[depth > 0], rtol=1e-5)
    assert g["opacities"][0, 0] == 0 and g["opacities"][1, 1] > 0
    np.testing.assert_allclose(g["colors"][3, 4], rgb[3, 4] / 255.0, atol=1e-6)
    # in the camera frame the same field sits at z = depth
    gc = gaussians_from_depth(rgb, depth, cam, frame="cam")
    np.testing.assert_allclose(gc["means"][..., 2][depth > 0], depth[depth > 0], rtol=1e-6)


def test_splat_arrays_frame_threshold_colouring_and_cap():
    rec = analytic_record(T=1, A=2)
    g = dict(rec.steps[0].gaussians)  # (V=2, H, W) pixel-aligned, world frame
    g["opacities"] = np.full_like(g["opacities"], 0.9)
    n = g["opacities"].size
    c, cov, rgb, op = views.splat_arrays(g, None, 0.0)
    assert c.shape == (n, 3) and cov.shape == (n, 3, 3) and rgb.shape == (n, 3) and op.shape == (n, 1)
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = (1, 2, 3)
    c2, cov2, _, _ = views.splat_arrays(g, T, 0.0)
    np.testing.assert_allclose(c2, c @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    assert cov.dtype == np.float16  # what viser sends
    np.testing.assert_allclose(
        cov2.astype(np.float32), T[:3, :3] @ cov.astype(np.float32) @ T[:3, :3].T, atol=1e-7, rtol=2e-3
    )
    g2 = {k: v.copy() for k, v in g.items()}
    g2["opacities"][0] = 0.01
    assert len(views.splat_arrays(g2, None, 0.05)[0]) == n // 2
    ids = views.view_ids(g)
    assert ids.shape == (n,) and set(ids) == {0, 1}
    _, _, rgbv, _ = views.splat_arrays(g, None, 0.0, color_by="view", views=ids)
    np.testing.assert_allclose(rgbv[0] * 255, views.agent_color(0), atol=0.5)
    np.testing.assert_allclose(rgbv[-1] * 255, views.agent_color(1), atol=0.5)
    assert len(views.splat_arrays(g, None, 0.0, max_gaussians=100)[0]) == 100


def test_gaussian_steps_hold_the_last_field():
    rec = analytic_record(T=9, every=4)
    np.testing.assert_array_equal(views.gaussian_steps(rec), [0, 0, 0, 0, 4, 4, 4, 4, 8])
    assert views.latest_chunk_index(rec, 6) == 4
    assert views.failure_step(rec) == 8
    assert views.failure_step(analytic_record(T=4, fail=False)) is None


def test_dispatched_grids_from_pixel_aligned_field_and_images():
    rec = analytic_record(T=1, A=2, W=20, H=16)
    grids = views.dispatched_grids(rec.steps[0], 2)
    assert set(grids) == {0, 1} and set(grids[0]) == set(views.GRID_CHANNELS)
    np.testing.assert_array_equal(grids[1]["colour"], rec.steps[0].gaussians["colors"][1])
    for chan in views.GRID_CHANNELS:
        img = views.grid_channel_image(grids[0][chan], chan)
        assert img.shape == (16, 20, 3) and img.dtype == np.uint8
    assert views.upscale(img, 80).shape == (64, 80, 3)
    # an explicit dispatch from the policy wins
    rec.steps[0].dispatched = {"agent1/depth": np.ones((4, 4), np.float32)}
    assert set(views.dispatched_grids(rec.steps[0], 2)) == {1}


def test_projection_and_overlay():
    W, H = 40, 30
    cam = Camera(intrinsics_from_fov(1.0, W, H), look_at((0, -1, 0), (0, 0, 0)), W, H)
    uv = views.project_path(cam, np.array([[0, 0, 0], [0, -2, 0]]))
    np.testing.assert_allclose(uv[0], [W / 2, H / 2], atol=1e-9)
    assert np.isnan(uv[1]).all()  # behind the camera
    img = np.zeros((H, W, 3), np.uint8)
    path = views.project_path(cam, np.array([[-0.2, 0, 0], [0.2, 0, 0.1]]))
    out = views.draw_paths(img, [path], [np.array([255, 0, 0], np.uint8)])
    assert out[..., 0].sum() > 0 and img.sum() == 0


def test_panda_fk_matches_franka_dh_at_zero():
    # Franka DH: d1+d3+d5 = 1.033, a7 = 0.088, flange 0.107 below link 7, TCP 0.1034 below the flange
    p = kinematics.PandaFK.tcp_positions(np.zeros((1, 7)))[0]
    np.testing.assert_allclose(p, [0.088, 0.0, 1.033 - 0.107 - 0.1034], atol=3e-3)
    rec = analytic_record(T=5)
    path = kinematics.executed_ee_path(rec)
    assert path.shape == (5, 2, 3) and np.isfinite(path).all()
    # arm 1's base is turned 180 degrees at x = +0.6: same joints, mirrored in x about the bases' midpoint
    np.testing.assert_allclose(path[:, 0, 0], -path[:, 1, 0], atol=1e-9)
    rec.steps[1].info["tcp_pos"] = np.ones((2, 3))
    np.testing.assert_array_equal(kinematics.executed_ee_path(rec)[1], np.ones((2, 3)))
    chunk = kinematics.chunk_ee_path(rec, 0)
    assert chunk.shape == (2, 8, 3)
    assert kinematics.chunk_ee_path(rec, 1) is None
    np.testing.assert_allclose(base_pose((1, 2, 0), 90)[:3, 0], [0, 1, 0], atol=1e-12)


def test_splat_arrays_crop_keeps_only_world_points_inside_the_box():
    rec = analytic_record(T=1, A=2)
    g = dict(rec.steps[0].gaussians)
    g["opacities"] = np.full_like(g["opacities"], 0.9)
    full, _, _, _ = views.splat_arrays(g, None, 0.0)
    lo, hi = full.min(0), full.max(0)
    mid = (lo + hi) / 2
    box = (tuple(lo - 1e-3), (float(mid[0]), float(hi[1] + 1e-3), float(hi[2] + 1e-3)))  # the x <= mid half
    c, cov, rgb, op = views.splat_arrays(g, None, 0.0, crop=box)
    inside = full[:, 0] <= mid[0]
    assert 0 < len(c) < len(full) and len(c) == inside.sum() == len(cov) == len(rgb) == len(op)
    np.testing.assert_allclose(c, full[inside], atol=1e-6)
    # the box is in the world frame: a field given in another frame is moved first, then cropped
    T = np.eye(4)
    T[:3, 3] = (10.0, 0.0, 0.0)
    moved = {**g, "means": g["means"] - T[:3, 3].astype(np.float32)}
    c2, _, _, _ = views.splat_arrays(moved, T, 0.0, crop=box)
    np.testing.assert_allclose(c2, c, atol=1e-4)
    assert len(views.splat_arrays(g, None, 0.0, crop=((100, 100, 100), (101, 101, 101)))[0]) == 0
