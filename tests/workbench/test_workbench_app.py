import threading

import numpy as np
import pytest

from tests.helpers.records import analytic_record
from workbench.app import views
from workbench.app.record_io import save_record
from workbench.app.server import AppConfig, start_server

# In-process server and render threads: each test takes seconds; a hang (a thread that never goes idle, a
# server that does not stop) fails here with a traceback instead of holding the run for the global timeout.
pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def served():
    started = []

    def start(record, **kw):
        server, app = start_server(
            record, port=0, config=kw.pop("config", AppConfig(image_width=64, crop_workspace=False)), **kw
        )  # the analytic table plane runs past the workspace box
        started.append((server, app))
        app.wait_idle()
        return server, app

    yield start
    for server, app in started:
        app.close()
        server.stop()


def test_binds_loopback_and_shows_first_step(served):
    rec = analytic_record(T=9, A=2)
    server, app = served(rec)
    assert server.get_host() == "127.0.0.1"
    n0 = int((rec.steps[0].gaussians["opacities"] > 0.05).sum())
    assert app.splats.buffer.shape == (n0, 8)  # 32 bytes per Gaussian
    assert set(app.frustums) == set(rec.cameras) and len(app.grid_images) == 2
    assert app.step_slider.max == 8
    assert "Analytic-test" in app.title.content and "failure" in app.title.content
    assert "24.250" in app.recon_md.content and "0.170" in app.recon_md.content  # PSNR / LPIPS of finetuned


def test_timeline_moves_everything(served):
    rec = analytic_record(T=9, A=2, every=4)
    _, app = served(rec)
    img0 = app.frustums["head_camera_agent0"].image.copy()
    md0 = app.status_md.content
    buf0 = app.splats.buffer.copy()
    app.step_slider.value = 5
    app.wait_idle()
    assert (
        app.state.step == 5 and "| step | 5 / 8 |" in app.status_md.content and md0 != app.status_md.content
    )
    assert not np.array_equal(img0, app.frustums["head_camera_agent0"].image)
    buf5 = app.splats.buffer.copy()
    assert not np.array_equal(buf0, buf5)  # step 5 shows the field reconstructed at step 4
    app.goto(6)
    app.wait_idle()
    assert app.state.step == 6 and np.array_equal(buf5, app.splats.buffer)  # held until the next policy call
    app.jump_to_failure()
    app.wait_idle()
    assert app.state.step == 8 and "timeout" in app.status_md.content
    assert app.success_button.disabled and not app.fail_button.disabled
    # executed path and current chunk as 3-D lines
    assert app.exec_lines.visible and app.chunk_lines.visible
    assert app.chunk_lines.points.shape == (2 * 7, 2, 3)


def test_gaussian_controls(served):
    rec = analytic_record(T=2, A=2)
    g = rec.steps[0].gaussians
    g["opacities"][0] = np.where(g["opacities"][0] > 0, 0.3, 0.0)
    _, app = served(rec)
    n_all = app.splats.buffer.shape[0]
    app.opacity_slider.value = 0.5
    app.wait_idle()
    assert app.splats.buffer.shape[0] == int((g["opacities"][1] > 0.5).sum()) < n_all
    app.opacity_slider.value = 0.0
    app.color_dropdown.value = "view"
    app.wait_idle()
    rgba = app.splats.buffer.view(np.uint8).reshape(-1, 32)[:, 28:31]
    np.testing.assert_array_equal(rgba[0], views.agent_color(0))
    np.testing.assert_array_equal(rgba[-1], views.agent_color(1))
    before = app.grid_images[0].image.copy()
    app.channel_dropdown.value = "depth"
    app.wait_idle()
    assert not np.array_equal(before, app.grid_images[0].image)
    app.frustum_checkbox.value = False
    app.wait_idle()
    assert not app.frustums["head_camera_agent0"].visible


def test_workspace_crop_toggle(served):
    rec = analytic_record(T=2, A=2)
    g = rec.steps[0].gaussians
    lo, hi = (np.asarray(b, np.float32) for b in views.WORKSPACE_BOUNDS)
    m = g["means"].reshape(-1, 3)
    visible = g["opacities"].reshape(-1) > 0.05
    inside = visible & ((m >= lo) & (m <= hi)).all(1)
    assert 0 < inside.sum() < visible.sum()  # the plane runs past the box: the crop has something to do
    _, app = served(rec, config=AppConfig(image_width=64))
    assert app.crop_checkbox.value and app.splats.buffer.shape[0] == inside.sum()
    assert "cropped to the workspace" in app.gaussian_md.content
    app.crop_checkbox.value = False
    app.wait_idle()
    assert app.splats.buffer.shape[0] == visible.sum() and "cropped" not in app.gaussian_md.content


def test_pretrained_finetuned_toggle(served):
    rec = analytic_record(T=3, A=2, every=1)
    for s in rec.steps:
        ft = s.gaussians
        pre = {k: v.copy() for k, v in ft.items()}
        pre["means"] = pre["means"] + np.float32(0.5)
        s.info["gaussians_by_model"] = {"pretrained": pre, "finetuned": ft}
    _, app = served(rec)
    assert tuple(app.model_dropdown.options) == ("pretrained", "finetuned")
    centre_ft = app.splats.buffer.view(np.float32).reshape(-1, 8)[:, :3].mean(0)
    app.model_dropdown.value = "pretrained"
    app.wait_idle()
    centre_pre = app.splats.buffer.view(np.float32).reshape(-1, 8)[:, :3].mean(0)
    np.testing.assert_allclose(centre_pre - centre_ft, 0.5, atol=1e-3)


def test_rollout_runs_in_a_worker_and_page_stays_live(served, tmp_path):
    release = threading.Event()
    seeds = []

    def rollout(seed):
        seeds.append(seed)
        assert release.wait(30)
        return analytic_record(T=4, A=3, seed=seed, fail=False)

    _, app = served(analytic_record(T=6), rollout_fn=rollout)
    app.seed_number.value = 1234
    worker = app.start_rollout(int(app.seed_number.value))
    assert worker is not None and app.start_rollout(1) is None  # one rollout at a time
    app.step_slider.value = 3  # scrubbing while the rollout runs
    app.wait_idle()
    assert app.state.step == 3 and "Running rollout" in app.rollout_md.content
    release.set()
    worker.join(30)
    app.wait_idle()
    assert seeds == [1234] and app.record.seed == 1234 and len(app.grid_images) == 3
    assert "success" in app.rollout_md.content and app.state.step == 0 and app.step_slider.max == 3
    assert not app.rollout_button.disabled


def test_record_menu_loads_only_offered_files(served, tmp_path):
    p = save_record(analytic_record(T=3, seed=77), tmp_path / "a.npz")
    _, app = served(None, records={"a.npz": p})
    assert app.record is None
    app.record_dropdown.value = "a.npz"
    app._load_selected()
    app.wait_idle()
    assert app.record.seed == 77
    app.records = {}
    app._load_selected()
    assert "not one of the offered records" in app.rollout_md.content


def test_play_advances_the_timeline(served):
    _, app = served(analytic_record(T=5))
    app.fps_slider.value = 30
    app.play_checkbox.value = True
    deadline = __import__("time").monotonic() + 10
    while app.state.step < 2 and __import__("time").monotonic() < deadline:
        __import__("time").sleep(0.05)
    app.play_checkbox.value = False
    assert app.state.step >= 2


def test_rollouts_can_be_enabled_after_the_first_frame(served):
    """serve shows the record first and loads the policy after; the button comes alive then."""
    _, app = served(analytic_record(T=6))
    assert app.rollout_button.disabled and app.start_rollout(5) is None
    app.set_rollout_fn(lambda seed: analytic_record(T=3, seed=seed, fail=False))
    assert not app.rollout_button.disabled
    worker = app.start_rollout(77)
    worker.join(30)
    app.wait_idle()
    assert app.record.seed == 77 and app.step_slider.max == 2
