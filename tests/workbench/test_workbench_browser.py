"""Real-browser test: Playwright driving Debian's chromium (software WebGL) against the served app."""

import contextlib
import shutil
import threading
import time

import numpy as np
import pytest

from tests.helpers import paths
from workbench.app.record_io import load_record
from workbench.app.replays import ResultsSource
from workbench.app.server import AppConfig, start_server

ARTIFACTS = paths.ARTIFACTS / "workbench"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install -y chromium)"),
]


def _coverage(rgba: np.ndarray) -> float:
    return float((rgba[..., 3] > 0).mean())


def _launch(p):
    return p.chromium.launch(
        executable_path=CHROMIUM,
        headless=True,
        args=["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"],
    )


@contextlib.contextmanager
def _served_page(rec, viewport: dict, **server_kw):
    """Serve `rec` and open it in headless chromium at `viewport`; yields (app, page, client) once the page's
    websocket is up, and closes the browser, app and server after."""
    playwright = pytest.importorskip("playwright.sync_api")
    server, app = start_server(rec, port=0, **server_kw)
    ready = threading.Event()
    server.on_client_connect(lambda _c: ready.set())
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        app.wait_idle()
        with playwright.sync_playwright() as p:
            browser = _launch(p)
            page = browser.new_page(viewport=viewport)
            page.goto(f"http://127.0.0.1:{server.get_port()}")
            assert ready.wait(90), "the page never opened a websocket"
            yield app, page, next(iter(server.get_clients().values()))
            browser.close()
    finally:
        app.close()
        server.stop()


def _until(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.2)


def test_browser_shows_gaussians_and_follows_the_timeline(lift_barrier_record):
    rec, _, _ = lift_barrier_record
    config = AppConfig(image_width=160, max_gaussians=6000)
    with _served_page(rec, {"width": 1000, "height": 700}, config=config) as (app, page, client):
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.position = (1.1, 0.0, 1.0)  # above the table, off every task camera
        client.camera.look_at = (0.0, 0.0, 0.05)
        page.get_by_text("LiftBarrier-rf", exact=False).first.wait_for(timeout=60_000)  # title panel
        time.sleep(3.0)  # splat fade-in and first sort
        with_splats = client.get_render(240, 320, transport_format="png", timeout=90)
        page.screenshot(path=str(ARTIFACTS / "workbench_step0.png"))
        app.splats.visible = False
        deadline = time.monotonic() + 30  # under full-suite load the hide can take longer to reach the page
        while True:
            time.sleep(1.5)
            without = client.get_render(240, 320, transport_format="png", timeout=90)
            if _coverage(without) < _coverage(with_splats) - 0.05 or time.monotonic() > deadline:
                break
        app.splats.visible = True
        from PIL import Image

        Image.fromarray(with_splats).save(ARTIFACTS / "render_with_gaussians.png")
        Image.fromarray(without).save(ARTIFACTS / "render_without_gaussians.png")
        assert _coverage(with_splats) > _coverage(without) + 0.05, (
            _coverage(with_splats),
            _coverage(without),
        )
        # where the Gaussians are, the render differs from the splat-free one
        diff = np.abs(with_splats[..., :3].astype(int) - without[..., :3].astype(int)).sum(-1) > 30
        assert diff.mean() > 0.05
        # move the timeline from the browser: type into the slider's number box
        box = page.locator("input:visible").filter(has_not_text="x").nth(0)
        for cand in page.locator("input:visible").all():
            if cand.input_value() == "0":
                box = cand
                break
        box.fill("4")
        box.press("Enter")
        deadline = time.monotonic() + 30
        while app.state.step != 4 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert app.state.step == 4, "the slider typed in the browser did not reach the server"
        app.wait_idle()
        page.get_by_text("Rollout", exact=True).click()  # the page opens on the Results tab
        page.get_by_text("4 / 5").first.wait_for(timeout=30_000)  # the status panel shows the new step
        time.sleep(2.0)
        later = client.get_render(240, 320, transport_format="png", timeout=90)
        assert np.abs(later.astype(int) - with_splats.astype(int)).sum(-1).astype(bool).mean() > 0.01
        page.get_by_text("Dispatch", exact=True).click()
        time.sleep(1.0)
        page.screenshot(path=str(ARTIFACTS / "workbench_step4_dispatch.png"))


def test_browser_opens_on_the_field_then_a_cell_and_its_failure_in_two_clicks(tmp_path):
    """What bare `serve` opens (the bundled record, the results view first), in a 1600x1000 window: the opening
    view shows the Gaussians, then one click on a row and one on a failure put its replay on the timeline."""
    rec = load_record(paths.ROOT / "recordings" / "sample_LiftBarrier-rf_seed1000.npz")
    results = ResultsSource(paths.ROOT / "results" / "cpu-lb-frames", tmp_path / "replays")
    viewport = {"width": 1600, "height": 1000}
    with _served_page(rec, viewport, config=AppConfig(), results=results) as (app, page, client):
        page.get_by_text("LiftBarrier-rf", exact=False).first.wait_for(timeout=60_000)
        time.sleep(4.0)  # splat fade-in and first sort
        # the opening view, as a new user gets it (the camera is not moved): the Gaussians are in sight,
        # left of the control panel, not hidden behind a frustum's picture
        with_splats = client.get_render(300, 480, transport_format="png", timeout=90)
        app.splats.visible = False
        time.sleep(3.0)
        without = client.get_render(300, 480, transport_format="png", timeout=90)
        app.splats.visible = True
        from PIL import Image

        Image.fromarray(with_splats).save(ARTIFACTS / "opening_view.png")
        Image.fromarray(without).save(ARTIFACTS / "opening_view_without_gaussians.png")
        free = slice(0, int(480 * (1 - 380 / 1600)))  # left of the control panel
        changed = np.abs(with_splats[..., :3].astype(int) - without[..., :3].astype(int)).sum(-1) > 30
        assert changed[:, free].mean() > 0.1, changed[:, free].mean()
        assert _coverage(with_splats) > _coverage(without) + 0.05, (
            _coverage(with_splats),
            _coverage(without),
        )
        # the results view is the first tab: a row, then a failure of that row
        page.get_by_text("DP · 84/100", exact=False).first.click()
        page.get_by_text("✗ seed 1069 · failure · 500 steps").first.click()
        _until(lambda: app.record is not rec and app.record.seed == 1069, 900, "the failure was not replayed")
        page.get_by_text("matches the log").first.wait_for(timeout=60_000)
        page.get_by_text("seed 1069, policy:dp, 500 steps, failure", exact=False).first.wait_for(
            timeout=30_000
        )
        page.screenshot(path=str(ARTIFACTS / "results_failure_open.png"))
        # the timeline moves: play from the page, and the step box in the page follows
        box = next(b for b in page.locator("input:visible").all() if b.input_value() == "0")
        page.locator("input[type=checkbox]:visible").first.check()
        _until(lambda: app.state.step >= 5, 60, "play in the page did not move the timeline")
        _until(lambda: box.input_value() not in ("", "0"), 30, "the page's step box did not follow")
        page.locator("input[type=checkbox]:visible").first.uncheck()
