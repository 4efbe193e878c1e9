"""Headless chromium for the README screenshot scripts and benchmarks/workbench_speed.py: finding it, starting it
with software WebGL, and the served app opened in it."""

from __future__ import annotations

import contextlib
import shutil
import sys
import threading

SOFTWARE_WEBGL = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"]


def require_chromium() -> str:
    """Debian's chromium binary; exits with one error line where there is none."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        sys.exit("error: needs Debian's chromium (apt-get install -y chromium)")
    return chromium


def launch(pw, chromium: str, *flags: str):
    """A headless chromium from Playwright `pw` with software WebGL (SwiftShader), plus `flags`."""
    return pw.chromium.launch(executable_path=chromium, headless=True, args=[*SOFTWARE_WEBGL, *flags])


@contextlib.contextmanager
def served_page(rec, chromium: str, viewport: dict, flags: tuple[str, ...] = (), **server_kw):
    """Serve `rec` in this process and open it in headless chromium at `viewport`; yields (app, page) once the
    page shows the record's task, and closes the browser, app and server after."""
    from playwright.sync_api import sync_playwright

    from workbench.app.server import start_server

    server, app = start_server(rec, port=0, **server_kw)
    ready = threading.Event()
    server.on_client_connect(lambda _c: ready.set())
    try:
        app.wait_idle()
        with sync_playwright() as pw:
            browser = launch(pw, chromium, *flags)
            page = browser.new_page(viewport=viewport)
            page.goto(f"http://127.0.0.1:{server.get_port()}")
            if not ready.wait(90):
                sys.exit("error: the page never opened a websocket")
            page.get_by_text(rec.task, exact=False).first.wait_for(timeout=60_000)
            yield app, page
            browser.close()
    finally:
        app.close()
        server.stop()
