"""What `serve` pays before its first frame: no torch for the CLI, no SAPIEN for the first frame.

Each check runs in a fresh interpreter: an earlier test in this process may have loaded either already.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from tests.helpers.paths import ROOT


def _run(code: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin"},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_cli_import_leaves_torch_and_sapien_out():
    out = _run("""
        import sys
        import workbench.cli
        print(sorted(m for m in ("torch", "sapien", "mani_skill") if m in sys.modules))
    """)
    assert out.strip() == "[]"


@pytest.mark.slow
def test_first_frame_does_not_wait_for_kinematics_and_overlays_follow():
    out = _run("""
        import sys
        from tests.helpers.records import analytic_record
        from workbench.app import kinematics
        from workbench.app.server import AppConfig, start_server

        server, app = start_server(analytic_record(T=9, A=2), port=0, config=AppConfig(image_width=64, fk_delay_s=3.0))
        app.goto(5)
        app.wait_idle(60, overlays=False)
        first = (app.splats is not None, kinematics.PandaFK.ready(), "sapien" in sys.modules, app.chunk_lines.visible)
        app.wait_idle(120)
        later = (kinematics.PandaFK.ready(), app.chunk_lines.visible, app.chunk_lines.points.shape)
        app.close(); server.stop()
        print(first, later)
    """)
    assert out.strip().splitlines()[-1] == "(True, False, False, False) (True, True, (14, 2, 3))"
