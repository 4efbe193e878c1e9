"""The Results and Compare tabs on the committed results (no replay here: those run in the slow tests), the A/B
drawing, and the A/B .rrd. Expected rows and seeds are the committed results' own, as the README quotes them."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from gaudp.errors import BadInputError
from gaudp.types import Camera, intrinsics_from_fov
from tests.helpers.cli import error_of, invoke
from tests.helpers.paths import ROOT
from tests.helpers.records import analytic_record, look_at, tiny_record
from workbench.app import compare_views as cv
from workbench.app.replays import ResultsSource
from workbench.app.server import AppConfig, start_server
from workbench.rerun_compare import write_compare_rrd

pytestmark = pytest.mark.timeout(300)  # the first read of the cells imports the simulator's task table
LB_FRAMES = ROOT / "results" / "cpu-lb-frames"
GAUDP_FAILURES = [1012, 1029, 1031, 1040, 1041, 1046]


def test_pad_record_holds_the_last_step():
    rec = analytic_record(T=5, fail=False)
    padded = cv.pad_record(rec, 9)
    assert cv.pad_record(rec, 5) is rec and rec.num_steps == 5
    assert [s.step for s in padded.steps] == list(range(9))
    for s in padded.steps[5:]:
        assert s.predicted_chunk is None and s.gaussians is None and "failure" not in s.info
        assert s.info["held_from"] == 4 and s.rgb is rec.steps[4].rgb and s.success
    assert cv.outcome(padded) == "success at step 2"
    assert cv.outcome(cv.pad_record(analytic_record(T=5, fail=True), 9)) == "failure after 5 steps"
    assert cv.step_at(rec, 7) == 4


def test_ab_image_draws_each_chunk_in_its_colour_on_both_pictures():
    W, H = 40, 30
    cam = Camera(intrinsics_from_fov(1.0, W, H), look_at((0, -1, 0), (0, 0, 0)), W, H)
    a = np.array([[[-0.02, 0, 0], [0.02, 0, 0]]])  # through the image centre
    b = np.array([[[0.25, 0, 0.15], [0.3, 0, 0.15]]])  # up and to the right of it
    black = np.zeros((H, W, 3), np.uint8)
    img = cv.ab_image(cam, (black, black), (a, b), width=160, labels=("dp", "gaudp"))
    half = 80
    assert img.shape == (H * 2 + 34, 2 * half, 3)
    for x0 in (0, half):  # both pictures
        centre = img[H, x0 + half // 2]
        np.testing.assert_allclose(centre, cv.COMPARE_COLORS[0], atol=40)
        right = img[: 2 * H, x0 + half // 2 + 4 : x0 + half]
        assert (np.abs(right.astype(int) - cv.COMPARE_COLORS[1]).sum(-1) < 60).any()
    assert img[2 * H :].max() > 200  # the legend strip has text


@pytest.fixture
def results_app(tmp_path):
    started = []

    def start(record):
        server, app = start_server(
            record,
            port=0,
            config=AppConfig(image_width=64),
            results=ResultsSource(LB_FRAMES, tmp_path / "cache"),
        )
        started.append((server, app))
        app.wait_idle()
        return app

    yield start
    for server, app in started:
        app.close()
        server.stop()


def test_results_tab_lists_every_cell_and_a_cell_its_episodes_failures_first(results_app):
    app = results_app(tiny_record(task="LiftBarrier-rf"))
    app.loader.join(240)
    names = list(app.row_buttons)
    assert names == [
        "LiftBarrier-rf/dp",
        "LiftBarrier-rf/dp@ddpm100",
        "LiftBarrier-rf/gaudp",
        "LiftBarrier-rf/gaudp@ddpm100",
        "LiftBarrier-rf/gaudp-unify_coords",
    ]
    assert app.row_buttons["LiftBarrier-rf/gaudp"].label == "GauDP · 94/100 [88–97%] · paper 72%"
    assert "5 evaluations" in app.results_md.content
    app.select(app.results.cell("LiftBarrier-rf/gaudp"))
    seeds = list(app.episode_buttons)
    assert seeds[:6] == GAUDP_FAILURES and len(seeds) == 100
    assert app.episode_buttons[1041].label == "✗ seed 1041 · failure · 500 steps"
    assert app.episode_buttons[1000].label == "✓ seed 1000 · success at step 82 · 83 steps"
    assert "94/100 = 94.0 % [87.5, 97.2], paper 72 %" in app.cell_md.content
    assert "checkpoints/gaudp_LiftBarrier-rf_cpu" in app.cell_md.content
    # seed by seed against DP: the failures DP solves are marked, the ones it fails too are not
    assert (
        "Against DP (cpu-lb-frames, 100 episodes) on the 100 seeds both ran: 94 against 84."
        in app.cell_md.content
    )
    assert app.episode_buttons[1012].label == "✗ seed 1012 · failure · 500 steps · DP solves it"
    assert "Cost (its plan's ledger): train 0.1 core-minutes; eval 0.13 core-hours." in app.cell_md.content
    # the ledger's train line is the link to a fixed checkpoint: the training behind it is results.json's
    assert "Its checkpoint trained 8,000 steps in 1.31 h of step time (results.json)." in app.cell_md.content
    app.select(app.results.cell("LiftBarrier-rf/gaudp-unify_coords"))  # the previous cell's buttons go
    assert list(app.episode_buttons)[:3] == [1040, 1041, 1000] and len(app.episode_buttons) == 100
    with pytest.raises(BadInputError, match="not one of the results"):
        app.results.cell("../../etc")


def test_compare_tab_offers_every_policy_of_the_task(results_app):
    app = results_app(tiny_record(task="LiftBarrier-rf"))
    # cpu-lb-frames' five cells (three DDPM-10, two DDPM-100) and the shipped DP3, which is in none of them
    assert app.choices_ready.wait(timeout=240), "the compare tab never listed its policies"
    options = app.a_dropdown.options
    assert len(options) == 6
    assert sum(o.startswith("dp3_LiftBarrier-rf_cpu · ") for o in options) == 1
    assert "GauDP (cpu-lb-frames) · checkpoints/gaudp_LiftBarrier-rf_cpu" in options
    assert "w/ unify coor. (cpu-lb-frames) · checkpoints/gaudp-unify_coords_LiftBarrier-rf_cpu" in options
    a, b = (app.choice(v) for v in (app.a_dropdown.value, app.b_dropdown.value))
    assert a.ckpt != b.ckpt and a.task == b.task == "LiftBarrier-rf"
    assert not app.compare_button.disabled and app.swap_button.disabled  # nothing to swap before a comparison
    assert app.start("no such policy", b.label, 1012) is None and "Pick A and B" in app.legend_md.content
    shown = tiny_record(task="LiftBarrier-rf")  # a replay of the GauDP cell on show: A follows it
    shown.meta["replay"] = {
        "cell": "LiftBarrier-rf/gaudp",
        "ckpt": str(ROOT / "checkpoints" / "gaudp_LiftBarrier-rf_cpu"),
    }
    app.set_record(shown)
    assert app.a_dropdown.value == "GauDP (cpu-lb-frames) · checkpoints/gaudp_LiftBarrier-rf_cpu"
    assert app.choice(app.b_dropdown.value).ckpt != app.choice(app.a_dropdown.value).ckpt


def test_a_shipped_policys_rollouts_take_the_protocol_of_the_cell_that_evaluated_it(tmp_path):
    """`serve --task T` rolls the shipped policy out under the protocol of the cell that ran it, so seed s is
    the table's episode s: the committed cells that evaluated each export's run, most episodes first."""
    source = ResultsSource(ROOT / "results", tmp_path / "cache")
    ck = ROOT / "checkpoints"
    cell = source.table_cell_of(ck / "gaudp_TakePhoto-rf_cpu", "TakePhoto-rf")
    # cpu-main's 100-episode cell; its robustness and probe cells are not the table's protocol
    assert cell.name == "cpu-main/TakePhoto-rf/gaudp"
    assert (cell.result["inference_steps"], cell.result["max_steps"]) == (10, 972)
    # the LiftBarrier-rf DP export: two plans evaluated its run with 100 episodes each; the first by name
    assert source.table_cell_of(ck / "dp_LiftBarrier-rf_cpu", "LiftBarrier-rf").name == (
        "cpu-lb-frames/LiftBarrier-rf/dp"
    )
    # no cell of another task, and no policy in a reconstructor's folder
    assert source.table_cell_of(ck / "gaudp_TakePhoto-rf_cpu", "LiftBarrier-rf") is None
    assert source.table_cell_of(ck / "recon_slim_cpu", "LiftBarrier-rf") is None


def test_serve_refuses_a_results_path_that_is_not_a_folder(tmp_path):
    line = error_of(invoke(["serve", "--results", str(tmp_path / "nowhere"), "--max-seconds", "0.1"]))
    assert line.startswith("error: --results: expected a folder of evaluations")
    (tmp_path / "f").write_text("")
    line = error_of(invoke(["serve", "--results", str(LB_FRAMES), "--cache-dir", str(tmp_path / "f")]))
    assert line.startswith("error: --cache-dir: expected a folder")


def test_record_compare_names_the_flag_for_bad_input(tmp_path):
    dp = str(ROOT / "checkpoints" / "dp_LiftBarrier-rf_cpu")
    assert error_of(invoke(["record", "--compare", dp, dp])) == "error: --compare: also pass --task TASK"
    line = error_of(invoke(["record", "--compare", dp, str(tmp_path), "--task", "LiftBarrier-rf"]))
    assert line.startswith("error: --compare: B ") and "no readable meta.json" in line
    line = error_of(invoke(["record", "--compare", dp, dp, "--task", "PlaceFood-rf"]))
    assert line == f"error: --compare: A {dp!r} is a policy of LiftBarrier-rf, not of --task PlaceFood-rf"
    line = error_of(invoke(["record", "--compare", dp, dp, "--rollout", "--task", "LiftBarrier-rf"]))
    assert "--compare A B takes two checkpoint dirs" in line


def _rows(store, entity):
    steps = []
    for chunk in store.stream().collect().stream():
        if chunk.entity_path == entity:
            rb = chunk.to_record_batch()
            if "step" in rb.schema.names:
                steps += rb.column("step").to_pylist()
    return sorted(steps)


def test_compare_rrd_holds_both_policies_on_one_timeline(tmp_path):
    rr.set_strict_mode(True)
    try:
        a, b = analytic_record(T=6, every=4, seed=0), analytic_record(T=9, every=4, seed=0, fail=False)
        path = write_compare_rrd(a, b, tmp_path / "ab.rrd", labels=("dp · run-a", "gaudp · run-b"))
    finally:
        rr.set_strict_mode(False)
    reader = RrdReader(str(path))
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    store = reader.store()
    ents = set(store.schema().entity_paths())
    cam = "head_camera_agent0"
    assert {
        "/world/A/gaussians/finetuned",
        "/world/B/gaussians/finetuned",
        "/world/A/pred",
        "/world/B/pred",
        f"/cams/{cam}/A/rgb",
        f"/cams/{cam}/B/rgb",
        f"/cams/{cam}/A/pred_B",
        f"/cams/{cam}/B/pred_A",
        "/legend",
        "/metrics/A/success",
    } <= ents
    assert _rows(store, f"/cams/{cam}/A/rgb") == list(range(6)) and _rows(
        store, f"/cams/{cam}/B/rgb"
    ) == list(range(9))
    assert _rows(store, "/world/B/pred") == [0, 4, 8]
    # B's chunks drawn into A's picture, also after A's episode ended (step 8: over A's last picture)
    assert _rows(store, f"/cams/{cam}/A/pred_B") == [0, 4, 8]
    assert _rows(store, f"/cams/{cam}/B/pred_A") == [0, 4]
    legend = " ".join(
        str(t)
        for c in store.stream().collect().stream()
        if c.entity_path == "/legend"
        for t in c.to_record_batch().column("TextDocument:text").to_pylist()
    )
    assert "dp · run-a" in legend and "gaudp · run-b" in legend
    with pytest.raises(BadInputError, match="need the same"):
        write_compare_rrd(a, analytic_record(T=3, seed=1), tmp_path / "x.rrd")


def test_two_policies_episodes_of_one_seed_get_their_own_files_and_recordings(tmp_path, monkeypatch):
    """The default .rrd name and recording id carry the policy (its checkpoint), so recording the same seed
    of two policies keeps both files, and the viewer does not merge them into one recording."""
    from workbench.rerun_log import write_rrd

    monkeypatch.chdir(tmp_path)
    paths = []
    for ckpt in (
        "/w/train/LiftBarrier-rf/gaudp/checkpoints/step_00008000",
        "/r/checkpoints/gaudp_LiftBarrier-rf_cpu",
    ):
        rec = analytic_record(T=3, seed=7)
        rec.meta["replay"] = {"ckpt": ckpt}
        paths.append(write_rrd(rec, None, gaussians_every=3))
    names = [p.name for p in paths]
    assert names[0] != names[1] and all(p.exists() for p in paths)
    assert names[0].startswith("Analytic-test_seed7_test_gaudp-")  # the run's name
    assert "_gaudp_LiftBarrier-rf_cpu-" in names[1]
    ids = {RrdReader(str(p)).recordings()[0] for p in paths}
    assert len(ids) == 2


def test_a_replays_text_gives_the_command_that_writes_it_to_rerun():
    """The page says where a replay is cached and how to scrub it in Rerun; a record that is no replay has no
    cache and no such line."""
    from workbench.app.panels.results import replay_markdown

    rec = analytic_record(T=3, seed=4)
    rec.meta["replay"] = {"cache": "/c/replays/LiftBarrier-rf/seed4_ab12.npz", "matches": True, "logged": {}}
    text = replay_markdown(rec)
    assert "`gaudp-workbench record --record /c/replays/LiftBarrier-rf/seed4_ab12.npz`" in text
    assert "matches the log" in text
    rec.meta["replay"] = {"matches": False, "logged": {}}
    assert "gaudp-workbench record" not in replay_markdown(rec)
