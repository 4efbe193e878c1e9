"""Real-browser test: Playwright driving Debian's chromium (software WebGL) against the served app."""

import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from workbench.app.server import AppConfig, start_server

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts" / "workbench"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install -y chromium)"),
]


def _coverage(rgba: np.ndarray) -> float:
    return float((rgba[..., 3] > 0).mean())


def test_browser_shows_gaussians_and_follows_the_timeline(lift_barrier_record):
    playwright = pytest.importorskip("playwright.sync_api")
    rec, _, _ = lift_barrier_record
    server, app = start_server(rec, port=0, config=AppConfig(image_width=160, max_gaussians=6000))
    ready = threading.Event()
    server.on_client_connect(lambda _c: ready.set())
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        app.wait_idle()
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"])
            page = browser.new_page(viewport={"width": 1000, "height": 700})
            page.goto(f"http://127.0.0.1:{server.get_port()}")
            assert ready.wait(90), "the page never opened a websocket"
            client = next(iter(server.get_clients().values()))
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
            assert _coverage(with_splats) > _coverage(without) + 0.05, (_coverage(with_splats), _coverage(without))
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
            page.get_by_text("4 / 5").first.wait_for(timeout=30_000)  # the status panel shows the new step
            time.sleep(2.0)
            later = client.get_render(240, 320, transport_format="png", timeout=90)
            assert np.abs(later.astype(int) - with_splats.astype(int)).sum(-1).astype(bool).mean() > 0.01
            page.get_by_text("Dispatch", exact=True).click()
            time.sleep(1.0)
            page.screenshot(path=str(ARTIFACTS / "workbench_step4_dispatch.png"))
            browser.close()
    finally:
        app.close()
        server.stop()
