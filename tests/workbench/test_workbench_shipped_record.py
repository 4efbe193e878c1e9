"""The shipped sample record shows GauDP as the paper defines it: every agent's dispatched Gaussians are in
that agent's own camera frame, so projected with its own intrinsics they land on the pixels they came from."""

import numpy as np
import pytest

from tests.helpers.paths import ROOT
from workbench.app import views
from workbench.app.record_io import load_record

SAMPLE = sorted(ROOT.glob("recordings/sample_*.npz"))


@pytest.mark.parametrize("path", SAMPLE, ids=[p.name for p in SAMPLE])
def test_dispatched_positions_reproject_onto_their_own_pixels(path):
    rec = load_record(path)
    agents = len(rec.agent_names)
    steps = [s for s in rec.steps if s.dispatched]
    assert steps, f"{path.name}: no step carries dispatched grids"
    for s in steps[:: max(1, len(steps) // 5)]:
        grids = views.dispatched_grids(s, agents)
        for a in range(agents):
            pos = grids[a]["position"].astype(np.float64)
            h, w = pos.shape[:2]
            cam = rec.cameras[f"head_camera_agent{a}"]
            K = np.diag([w / cam.width, h / cam.height, 1.0]) @ np.asarray(cam.K)
            uv = pos @ K.T
            uv = uv[..., :2] / uv[..., 2:]
            ys, xs = np.mgrid[0:h, 0:w]
            err = np.linalg.norm(uv - np.stack([xs + 0.5, ys + 0.5], -1), axis=-1)
            # every cell, to the record's float16 positions: a relative 2^-11 in x and in z, carried to u
            assert err.max() <= w * 2.0**-10, f"{path.name} agent {a}: {err.max():.3f} px off its own pixel"
