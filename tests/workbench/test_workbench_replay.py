"""Replays of committed evaluations reproduce what the eval logged, through the path the Results tab takes.

Real simulator, shipped checkpoints, the committed cpu-lb-frames protocol (DDPM-10, the task's 500-step
limit). The expected outcomes are the committed episodes.jsonl lines, written out here.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from rerun.chunk import RrdReader

from tests.helpers.cli import invoke
from tests.helpers.paths import ROOT
from tests.helpers.records import tiny_record
from workbench.app import compare_views as cv
from workbench.app.replays import ResultsSource
from workbench.app.server import AppConfig, start_server

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1500)]
LB_FRAMES = ROOT / "results" / "cpu-lb-frames"


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("replays")


@pytest.mark.parametrize(
    ("cell", "seed", "success", "steps", "first"),
    [
        ("LiftBarrier-rf/dp", 1012, True, 53, 52),  # the evaluated checkpoint itself (a float16 export)
        ("LiftBarrier-rf/dp", 1069, False, 500, None),  # a failure: the whole step limit
        ("LiftBarrier-rf/gaudp", 1058, True, 53, 52),  # the float16 export of the evaluated float32 run
    ],
)
def test_a_replay_reproduces_the_logged_outcome_and_step_count(cache, cell, seed, success, steps, first):
    source = ResultsSource(LB_FRAMES, cache)
    c = source.cell(cell)
    logged = c.episode(seed)
    assert (logged.success, logged.steps, logged.first_success_step) == (success, steps, first)
    rep = source.open(c, seed)
    rec = rep.record
    assert not rep.cached
    assert (rec.success, rec.meta["steps"], rec.num_steps) == (success, steps, steps)
    assert (rec.first_success_step() if success else None) == first
    assert rec.meta["replay"]["matches"] and rec.meta["replay"]["logged"]["steps"] == steps
    assert all(set(s.rgb) == set(rec.cameras) and len(rec.cameras) == 3 for s in rec.steps)  # every camera
    calls = [s for s in rec.steps if s.predicted_chunk is not None]
    assert len(calls) == -(-steps // 6) and all(
        s.gaussians is not None for s in calls
    )  # a chunk every Ta = 6
    if cell.endswith("gaudp"):
        assert (
            "float16 export of the evaluated run" in rec.meta["replay"]["checkpoint"]
            or rec.meta["replay"]["rule"] == "recorded"
        )
        assert set(calls[0].dispatched) >= {"agent0/colour", "agent1/depth"}
        assert calls[0].info["gaussians_model"] == "finetuned"
    else:
        assert (
            calls[0].info["gaussians_model"] == "depth"
        )  # the simulator's depth: DP has no field of its own

    # opened again, by a new source on the same cache folder: read from disk, nothing simulated
    mtime = rep.path.stat().st_mtime_ns
    again = ResultsSource(LB_FRAMES, cache).open(source.cell(cell), seed)
    assert again.cached and again.path == rep.path and rep.path.stat().st_mtime_ns == mtime
    assert again.record.meta["replay"]["matches"] and again.record.num_steps == steps
    np.testing.assert_array_equal(again.record.steps[-1].qpos, rec.steps[-1].qpos)


def test_serves_rollout_of_a_shipped_policy_is_the_tables_episode(cache):
    """The Rollout tab's button on a shipped policy (`serve --task T`) runs the cell's protocol: seed 1012 of
    the LiftBarrier-rf DP export is cpu-lb-frames' logged success in 53 steps, and the tab says so."""
    from workbench.commands.serve import policy_rollout_fn

    rollout = policy_rollout_fn(
        ROOT / "checkpoints" / "dp_LiftBarrier-rf_cpu",
        "LiftBarrier-rf",
        "cpu",
        ResultsSource(LB_FRAMES, cache),
    )
    rec = rollout(1012)
    assert (rec.success, rec.num_steps) == (True, 53)
    note = rec.meta["rollout_note"]
    assert note.startswith(
        "Under the protocol of `LiftBarrier-rf/dp` (10 denoising steps, the task's step limit"
    )
    assert "it logged success in 53 steps: matches" in note


def test_record_compare_writes_one_ab_recording(cache, tmp_path):
    out = tmp_path / "ab.rrd"
    dp, gaudp = (
        ROOT / "checkpoints" / "dp_LiftBarrier-rf_cpu",
        ROOT / "checkpoints" / "gaudp_LiftBarrier-rf_cpu",
    )
    res = invoke(
        [
            "record",
            "--compare",
            str(dp),
            str(gaudp),
            "--task",
            "LiftBarrier-rf",
            "--seed",
            "1058",
            "--inference-steps",
            "10",
            "--device",
            "cpu",
            "--cache-dir",
            str(cache),
            "--out",
            str(out),
        ]
    )
    assert res.exit_code == 0, res.output
    assert "A: policy:dp, success in 57 steps" in res.output  # as the DP cell logged seed 1058
    assert "B: policy:gaudp, success in" in res.output
    reader = RrdReader(str(out))
    assert len(reader.blueprints()) == 1
    ents = set(reader.store().schema().entity_paths())
    assert {
        "/world/A/pred",
        "/world/B/gaussians/finetuned",
        "/world/A/gaussians/depth",
        "/cams/head_camera_global/A/pred_B",
        "/cams/head_camera_global/B/pred_A",
        "/legend",
    } <= ents


def test_compare_tab_plays_two_policies_on_one_timeline(cache):
    server, app = start_server(
        tiny_record(task="LiftBarrier-rf"),
        port=0,
        config=AppConfig(image_width=96),
        results=ResultsSource(LB_FRAMES, cache),
    )
    try:
        app.wait_idle()
        deadline = time.monotonic() + 300
        while len(app.a_dropdown.options) < 5:
            assert time.monotonic() < deadline, "the Compare tab never listed the task's policies"
            time.sleep(0.2)
        a = next(o for o in app.a_dropdown.options if o.startswith("GauDP (cpu-lb-frames)"))
        b = next(o for o in app.a_dropdown.options if o.startswith("DP (cpu-lb-frames)"))
        app.start(a, b, 1058).join(1200)
        # GauDP succeeds at step 52 (53 steps), DP at step 56 (57 steps), as the cells logged seed 1058
        assert app.record.num_steps == app.other.num_steps == 57
        assert app.record.steps[-1].info["held_from"] == 52 and "held_from" not in app.other.steps[-1].info
        assert "success at step 52" in app.legend_md.content and "success at step 56" in app.legend_md.content
        assert set(app.compare_images) == set(app.record.cameras)
        app.goto(20)
        app.wait_idle()
        assert app.compare_chunks.visible and app.compare_executed.visible
        img = app.compare_images["head_camera_agent0"].image
        for colour in cv.COMPARE_COLORS:  # both policies' chunks in the same camera picture
            assert (np.abs(img.astype(int) - colour).sum(-1) < 40).sum() > 4
        app.swap()  # B on the page (its depth field in 3-D), A now the other, same step
        app.wait_idle()
        assert (
            app.record.source == "policy:dp" and app.other.source == "policy:gaudp" and app.state.step == 20
        )
    finally:
        app.close()
        server.stop()
