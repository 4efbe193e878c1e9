"""The workbench on real simulator steps (LiftBarrier-rf, fast profile)."""

import numpy as np
from rerun.chunk import RrdReader

from workbench.app import kinematics, views
from workbench.app.server import AppConfig, start_server
from workbench.rerun_log import write_rrd


def test_fk_overlay_matches_the_simulator(lift_barrier_record):
    rec, tcp, _ = lift_barrier_record
    path = kinematics.executed_ee_path(rec)
    np.testing.assert_allclose(path, tcp, atol=2e-3)  # our FK + base poses vs the sim's own TCP link
    # the TCP projects inside its own agent camera's image, in front of it
    for a in range(len(rec.agent_names)):
        cam = rec.cameras[f"head_camera_agent{a}"]
        uv = views.project_path(cam, tcp[:1, a])
        assert 0 <= uv[0, 0] < cam.width and 0 <= uv[0, 1] < cam.height


def test_depth_gaussians_land_on_the_rendered_surface(lift_barrier_record):
    rec, _, _ = lift_barrier_record
    s = rec.steps[0]
    c, _, _, _ = views.splat_arrays(s.gaussians, s.gaussians_frame_world_from, 0.0)
    # seen from the global camera, the world-frame Gaussian centres agree with its rendered depth
    cam = rec.cameras["head_camera_global"]
    uv, z = cam.project(c.astype(np.float64))
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    d = s.depth["head_camera_global"][uv[ok, 1].astype(int), uv[ok, 0].astype(int)]
    visible = np.abs(z[ok] - d) < 0.02
    assert ok.mean() > 0.5 and visible.mean() > 0.5  # most are on a surface the global camera also sees


def test_app_and_rrd_on_sim_record(lift_barrier_record, tmp_path):
    rec, _, _ = lift_barrier_record
    server, app = start_server(rec, port=0, config=AppConfig(image_width=96))
    try:
        app.wait_idle()
        n = app.splats.buffer.shape[0]
        assert n > 0.5 * 2 * 96 * 128
        app.step_slider.value = 3
        app.wait_idle()
        assert app.state.step == 3 and app.chunk_lines.visible
    finally:
        app.close()
        server.stop()
    path = write_rrd(rec, tmp_path / "sim.rrd")
    ents = set(RrdReader(str(path)).store().schema().entity_paths())
    assert {"/world/gaussians/finetuned", "/world/cams/head_camera_global/rgb", "/world/pred"} <= ents
