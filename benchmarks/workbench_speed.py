"""Workbench speed: scrubbing a 500-step record with 50k Gaussians, and time to first frame after `serve`.

Scrub: steps drawn per second by the app's render thread (everything a step change sends: splats,
frustum images with projected chunks, grid images, lines, markdown), for sequential scrubbing and for the
worst case where every step brings a new Gaussian field and nothing is cached, against a naive baseline
in the same run (re-create the splat node and recompute everything per step). Goal >= 10 steps/s.
First frame: `gaudp-workbench serve --record` started as a subprocess, a headless Chromium (already
running, as a user's browser would be) opens the page; time from process start until the canvas shows
the Gaussians. Goal <= 5 s.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gaudp.types import Camera, EpisodeRecord, StepRecord, intrinsics_from_fov  # noqa: E402
from scripts.headless_chromium import launch  # noqa: E402
from tests.helpers.records import look_at, plane_depth  # noqa: E402
from workbench.app import views  # noqa: E402
from workbench.app.depth_gaussians import gaussians_from_depth, stack_views  # noqa: E402
from workbench.app.record_io import save_record  # noqa: E402
from workbench.app.server import AppConfig, start_server  # noqa: E402


def make_record(
    T: int = 500, every: int = 8, gh: int = 125, gw: int = 200, A: int = 2, seed: int = 0
) -> EpisodeRecord:
    """T steps, 96x128 cameras, a new A x gh x gw (= 50k for 2 x 125 x 200) field at every policy call."""
    rng = np.random.default_rng(seed)
    W, H = 128, 96
    eyes = [(-0.5, 0.1, 0.4), (0.5, -0.1, 0.4)]
    cams = {
        f"head_camera_agent{i}": Camera(
            intrinsics_from_fov(np.pi / 2, W, H), look_at(eyes[i], (0, 0, 0)), W, H
        )
        for i in range(A)
    }
    cams["head_camera_global"] = Camera(
        intrinsics_from_fov(np.pi / 2, W, H), look_at((0, -0.7, 0.6), (0, 0, 0)), W, H
    )
    gcams = {
        n: Camera(intrinsics_from_fov(np.pi / 2, gw, gh), c.world_from_cam, gw, gh) for n, c in cams.items()
    }
    gdepth = {n: plane_depth(c) for n, c in gcams.items()}
    depth = {n: plane_depth(c) for n, c in cams.items()}
    home = np.array([0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4])
    bases = np.tile(np.eye(4), (A, 1, 1))
    bases[:, 0, 3] = [-0.6, 0.6][:A]
    bases[1, :2, :2] = [[-1, 0], [0, -1]]
    steps = []
    for t in range(T):
        rgb = {n: rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for n in cams}
        call = t % every == 0
        g = None
        if call:
            g = stack_views(
                [
                    gaussians_from_depth(
                        rng.integers(0, 255, (gh, gw, 3), dtype=np.uint8),
                        gdepth[n] * (1 + 0.01 * rng.standard_normal((gh, gw))).astype(np.float32),
                        gcams[n],
                    )
                    for n in list(cams)[:A]
                ]
            )
        q = np.concatenate([home + 0.3 * np.sin(t / 40), [0.04, 0.04]])
        chunk = np.concatenate(
            [np.tile(home, (A, 8, 1)) + 0.02 * np.arange(8)[None, :, None], np.ones((A, 8, 1))], -1
        )
        steps.append(
            StepRecord(
                step=t,
                rgb=rgb,
                depth=depth,
                qpos=np.tile(q, (A, 1)),
                action=np.tile(np.append(q[:7], 1.0), (A, 1)),
                predicted_chunk=chunk if call else None,
                gaussians=g,
                gaussians_frame_world_from=np.eye(4) if call else None,
                policy_latency_s=0.05 if call else None,
            )
        )
    return EpisodeRecord(
        "Bench",
        seed,
        cams,
        [f"panda-{i}" for i in range(A)],
        steps,
        success=False,
        source="bench",
        meta={"agent_base_poses": bases},
    )


def scrub(app, order) -> float:
    app.wait_idle()
    t0 = time.perf_counter()
    for t in order:
        app.step_slider.value = int(t)
        app.wait_idle(120)  # every step fully drawn, no coalescing
    return len(order) / (time.perf_counter() - t0)


def naive_scrub(server, record: EpisodeRecord, order) -> float:
    """Baseline: what a direct script does per step: new splat node, covariances in torch, all images."""
    import torch

    from gaudp.types import Gaussians

    gsteps = views.gaussian_steps(record)
    t0 = time.perf_counter()
    for t in order:
        s = record.steps[gsteps[t]]
        g = Gaussians.from_numpy(
            {
                k: v.reshape(-1, v.shape[-1]) if k != "opacities" else v.reshape(-1)
                for k, v in s.gaussians.items()
            }
        )
        with torch.no_grad():
            cov = g.covariances().numpy()
        h = server.scene.add_gaussian_splats(
            "/naive", g.means.numpy(), cov, g.colors.numpy(), g.opacities.numpy()[:, None]
        )
        for name in record.cameras:
            server.scene.add_camera_frustum(f"/naive_cam/{name}", 1.0, 1.3, image=record.steps[t].rgb[name])
        h.remove()
    return len(order) / (time.perf_counter() - t0)


def first_frame(path: Path, timeout: float = 60.0) -> dict:
    chromium = shutil.which("chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return {"skipped": "playwright not installed"}
    if chromium is None:
        return {"skipped": "chromium not installed"}
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    exe = ROOT / ".venv" / "bin" / "gaudp-workbench"
    with sync_playwright() as p:
        browser = launch(p, chromium)
        page = browser.new_page(viewport={"width": 800, "height": 600})
        cdp = page.context.new_cdp_session(page)  # raw CDP captures: ~2x cheaper than page.screenshot here
        marks: dict[str, float] = {}
        t0 = time.perf_counter()

        def on_socket(ws) -> None:
            marks.setdefault("ws_open_s", time.perf_counter() - t0)
            ws.on(
                "framereceived", lambda _f: marks.setdefault("ws_first_message_s", time.perf_counter() - t0)
            )

        page.on("websocket", on_socket)
        proc = subprocess.Popen(
            [str(exe), "serve", "--record", str(path), "--port", str(port), "--preset", "cpu"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            text=True,
        )

        def watch() -> None:
            for line in proc.stdout:
                if "workbench: http" in line:
                    marks["bound_s"] = time.perf_counter() - t0
                if "first frame ready" in line:
                    marks["server_frame_ready_s"] = time.perf_counter() - t0

        import threading

        threading.Thread(target=watch, daemon=True).start()
        try:
            t_http = None
            while time.perf_counter() - t0 < timeout:
                try:
                    page.goto(f"http://127.0.0.1:{port}", timeout=2000)
                    t_http = time.perf_counter() - t0
                    break
                except Exception:
                    time.sleep(0.05)
            if t_http is None:
                return {"error": "server never answered"}
            import base64

            import cv2

            shots, shot_s = 0, []
            while time.perf_counter() - t0 < timeout:
                ts = time.perf_counter()
                r = cdp.send(
                    "Page.captureScreenshot",
                    {
                        "format": "jpeg",
                        "quality": 60,
                        "optimizeForSpeed": True,
                        "clip": {"x": 0, "y": 150, "width": 400, "height": 400, "scale": 0.5},
                    },
                )
                img = cv2.imdecode(np.frombuffer(base64.b64decode(r["data"]), np.uint8), cv2.IMREAD_COLOR)
                shots += 1
                shot_s.append(time.perf_counter() - ts)
                sat = (img.max(-1).astype(int) - img.min(-1).astype(int)) > 60  # coloured splats, not grey UI
                if sat.mean() > 0.02:
                    # the splats were on screen at most one capture earlier than this returned
                    return {
                        "http_s": t_http,
                        **marks,
                        "first_frame_s": time.perf_counter() - t0,
                        "captures": shots,
                        "capture_s_median": float(np.median(shot_s)),
                    }
                time.sleep(0.05)
            return {"http_s": t_http, **marks, "error": "no frame with Gaussians within the timeout"}
        finally:
            proc.terminate()
            proc.wait(10)
            browser.close()


def main() -> None:
    t0 = time.perf_counter()
    record = make_record()
    n = record.steps[0].gaussians["opacities"].size
    print(
        f"record: {record.num_steps} steps, {n} Gaussians per field, "
        f"{(views.gaussian_steps(record) == np.arange(record.num_steps)).sum()} fields, built in "
        f"{time.perf_counter() - t0:.1f} s"
    )
    server, app = start_server(record, port=0, config=AppConfig(max_gaussians=None))
    try:
        seq = scrub(app, range(record.num_steps))
        field_steps = np.arange(0, record.num_steps, 8)
        app.config.cache_fields = 0
        app._splat_cache.clear()
        worst = scrub(app, np.tile(field_steps, 2)[:100])
        base = naive_scrub(server, record, np.tile(field_steps, 2)[:40])
    finally:
        app.close()
        server.stop()
    print(f"scrub sequential 500 steps:        {seq:6.1f} steps/s")
    print(f"scrub new 50k field every step:    {worst:6.1f} steps/s (no cache)")
    print(f"naive baseline, new field per step:{base:6.1f} steps/s  -> ratio ours/naive {worst / base:.2f}x")
    print(f"goal >= 10 steps/s: {'met' if min(seq, worst) >= 10 else 'NOT met'}")
    with tempfile.TemporaryDirectory() as d:
        small = make_record(T=100, gh=96, gw=128)  # what the fast profile's 2 agent cameras give: 24.6k
        path = save_record(small, Path(d) / "r.npz")
        ff = first_frame(path)
    print(f"first frame after `serve` starts (100 steps, 24.6k Gaussians, headless SwiftShader): {ff}")
    if "first_frame_s" in ff:
        print(
            f"goal <= 5 s (browser shows the Gaussians): {'met' if ff['first_frame_s'] <= 5 else 'NOT met'}"
        )
    if "server_frame_ready_s" in ff:
        print(
            f"server side, first frame drawn and queued: {ff['server_frame_ready_s']:.2f} s after process start"
        )


if __name__ == "__main__":
    main()
