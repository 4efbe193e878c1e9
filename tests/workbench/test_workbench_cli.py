import os

import numpy as np
import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from gaudp.data import Episode, EpisodeStore, StoreSpec
from gaudp.errors import BadInputError
from tests.helpers.records import analytic_record
from workbench.app.record_io import load_record, save_record
from workbench.cli import app
from workbench.commands.serve import list_records, resolve_in

runner = CliRunner()


def _run(*args):
    r = runner.invoke(app, list(args))
    return r.exit_code, r.output + (
        str(r.exception) if r.exception and not isinstance(r.exception, SystemExit) else ""
    )


def test_record_from_saved_record(tmp_path):
    p = save_record(analytic_record(T=5), tmp_path / "r.npz")
    code, out = _run("record", "--record", str(p), "--out", str(tmp_path / "r.rrd"))
    assert code == 0, out
    assert "/world/gaussians/finetuned" in RrdReader(str(tmp_path / "r.rrd")).store().schema().entity_paths()


def test_record_from_episode_store(lift_barrier_record, tmp_path):
    rec, _, _ = lift_barrier_record
    cams = list(rec.cameras)
    T, A = rec.num_steps, len(rec.agent_names)
    ep = Episode(
        seed=rec.seed,
        success=False,
        rgb={c: np.stack([s.rgb[c] for s in rec.steps]) for c in cams},
        depth={c: np.stack([s.depth[c] for s in rec.steps]) for c in cams},
        K={c: np.tile(rec.cameras[c].K, (T, 1, 1)).astype(np.float32) for c in cams},
        world_from_cam={
            c: np.tile(rec.cameras[c].world_from_cam, (T, 1, 1)).astype(np.float32) for c in cams
        },
        qpos=np.stack([s.qpos for s in rec.steps]).astype(np.float32),
        state=np.stack([s.action.reshape(-1) for s in rec.steps]).astype(np.float32),
        action=np.stack([s.action.reshape(-1) for s in rec.steps]).astype(np.float32),
    )
    spec = StoreSpec(
        rec.task,
        "fast",
        A,
        {c: (rec.cameras[c].height, rec.cameras[c].width) for c in cams},
        [f"head_camera_agent{i}" for i in range(A)],
    )
    store = EpisodeStore.create_or_open(tmp_path / "store", spec)
    store.write_episode(ep)
    out_rrd, out_npz = tmp_path / "x.rrd", tmp_path / "x.npz"
    code, out = _run(
        "record",
        "--store",
        str(tmp_path / "store"),
        "--episode",
        "0",
        "--out",
        str(out_rrd),
        "--npz",
        str(out_npz),
        "--gaussians-every",
        "3",
    )
    assert code == 0, out
    back = load_record(out_npz)
    assert (
        back.source == "dataset" and back.num_steps == T and back.meta["agent_base_poses"].shape == (A, 4, 4)
    )
    assert [s.gaussians is not None for s in back.steps] == [t % 3 == 0 for t in range(T)]
    np.testing.assert_array_equal(back.steps[2].rgb[cams[0]], rec.steps[2].rgb[cams[0]])
    ents = set(RrdReader(str(out_rrd)).store().schema().entity_paths())
    assert "/world/exec/panda-0" in ents and "/world/gaussians/depth" in ents
    code, out = _run("record", "--store", str(tmp_path / "store"), "--episode", "5", "--out", str(out_rrd))
    assert code != 0 and "--episode" in out


def test_bad_flags_are_one_line_errors(tmp_path):
    for args, needle in [
        (("serve", "--record", str(tmp_path / "nope.npz")), "no such file"),
        (("serve", "--record", str(tmp_path / "a.txt")), ".npz"),
        (("serve", "--ckpt", "x.safetensors"), "--task"),
        (("record", "--out", "x.rrd"), "exactly one"),
        (("record", "--record", "a.npz", "--out", "x.png"), ".rrd"),
    ]:
        code, out = _run(*args)
        assert code != 0 and needle in out, (args, out)


def test_serve_binds_loopback_and_stops(tmp_path):
    p = save_record(analytic_record(T=3), tmp_path / "r.npz")
    code, out = _run("serve", "--record", str(p), "--port", "0", "--max-seconds", "0.5", "--preset", "tiny")
    assert code == 0, out
    assert "http://127.0.0.1:" in out


def test_bare_serve_opens_the_bundled_default():
    code, out = _run("serve", "--port", "0", "--max-seconds", "0.5", "--preset", "tiny")
    assert code == 0, out
    assert "the bundled default: --record" in out and "sample_" in out and "first frame ready" in out


def test_records_menu_stays_inside_its_folder(tmp_path):
    root = tmp_path / "recordings"
    (root / "sub").mkdir(parents=True)
    save_record(analytic_record(T=2), root / "sub" / "a.npz")
    outside = save_record(analytic_record(T=2), tmp_path / "secret.npz")
    os.symlink(outside, root / "link.npz")
    menu = list_records([root, tmp_path / "missing"])
    assert list(menu) == ["recordings/sub/a.npz"]
    for bad in ("../secret.npz", "/etc/passwd", "sub/../../secret.npz", "link.npz", ""):
        with pytest.raises(BadInputError):
            resolve_in(root, bad)
    assert resolve_in(root, "sub/a.npz") == (root / "sub" / "a.npz").resolve()


def test_without_a_results_folder_the_tabs_get_none_to_browse(monkeypatch, tmp_path):
    """An install with no results/ (and no --results): the Results tab is handed nothing, so it says there
    is no results folder instead of reading one that does not exist; a named folder is browsed."""
    import workbench.commands.serve as serve

    monkeypatch.setattr(serve, "default_results", lambda: None)
    assert serve.results_source(None, None) is None
    (tmp_path / "plan").mkdir()
    assert serve.results_source(tmp_path / "plan", None).results_dir == (tmp_path / "plan").resolve()
