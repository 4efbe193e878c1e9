import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from gaudp.errors import BadInputError
from tests.helpers.records import analytic_record
from workbench.rerun_log import write_rrd


def _rows(store, entity, column=None):
    """(steps, values) of every row logged at `entity` on the step timeline."""
    steps, values = [], []
    for chunk in store.stream().collect().stream():
        if chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        if "step" not in rb.schema.names or (column is not None and column not in rb.schema.names):
            continue  # static rows (styling, poses) live in their own chunks
        steps += rb.column("step").to_pylist()
        if column is not None:
            values += rb.column(column).to_pylist()
    return steps, values


@pytest.fixture(autouse=True)
def _strict():
    rr.set_strict_mode(True)  # bad arguments raise instead of becoming warnings
    yield
    rr.set_strict_mode(False)


def test_rrd_round_trip_entities_and_counts(tmp_path):
    T, A = 10, 2
    rec = analytic_record(T=T, A=A, every=4)
    path = write_rrd(rec, tmp_path / "ep.rrd")
    reader = RrdReader(str(path))
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    store = reader.store()
    ents = set(store.schema().entity_paths())
    for cam in rec.cameras:
        assert {
            f"/world/cams/{cam}",
            f"/world/cams/{cam}/rgb",
            f"/world/cams/{cam}/depth",
            f"/world/cams/{cam}/pred",
        } <= ents
        assert _rows(store, f"/world/cams/{cam}/rgb")[0] == list(range(T))
        assert _rows(store, f"/world/cams/{cam}/pred")[0] == [0, 4, 8]
    for a in rec.agent_names:
        assert {f"/robot/{a}/qpos", f"/robot/{a}/gripper", f"/world/exec/{a}", f"/dispatch/{a}/depth"} <= ents
        steps, vals = _rows(store, f"/robot/{a}/qpos", "Scalars:scalars")
        assert steps == list(range(T)) and len(vals[0]) == 9
        assert _rows(store, f"/dispatch/{a}/colour")[0] == [0, 4, 8]
    # Gaussians: three fields, every valid pixel of both agent views, quaternions converted to xyzw
    steps, centers = _rows(store, "/world/gaussians/finetuned", "GaussianSplats3D:centers")
    assert steps == [0, 4, 8]
    g = rec.steps[0].gaussians
    valid = g["opacities"].reshape(-1) > 1 / 255
    assert len(centers[0]) == valid.sum()
    np.testing.assert_allclose(np.array(centers[0]), g["means"].reshape(-1, 3)[valid], atol=1e-6)
    _, quats = _rows(store, "/world/gaussians/finetuned", "GaussianSplats3D:quaternions")
    wxyz = g["quats"].reshape(-1, 4)[valid][0]
    np.testing.assert_allclose(quats[0][0], [*wxyz[1:], wxyz[0]], atol=1e-6)
    steps, preds = _rows(store, "/world/pred", "LineStrips3D:strips")
    assert steps == [0, 4, 8] and len(preds[0]) == A and len(preds[0][0]) == 8
    # the executed path grows by one point a step
    _, strips = _rows(store, f"/world/exec/{rec.agent_names[0]}", "LineStrips3D:strips")
    assert [len(s[0]) for s in strips] == list(range(1, T + 1))
    # success/failure events in the text log
    _, texts = _rows(store, "/log", "TextLog:text")
    assert any("failure at step 9: timeout" in t for t in texts)
    # two timelines: the step index and simulated time, one control period (0.05 s) a step
    names = {str(c) for c in store.schema().index_columns()}
    assert {"Index(timeline:step)", "Index(timeline:sim_time)"} <= names
    times = []
    for chunk in store.stream().collect().stream():
        if chunk.entity_path == "/world/pred":
            times += [t.total_seconds() for t in chunk.to_record_batch().column("sim_time").to_pylist()]
    assert times == pytest.approx([0.0, 0.2, 0.4])  # the chunks of steps 0, 4 and 8


def test_rrd_gaussian_budget_and_bad_input(tmp_path):
    rec = analytic_record(T=9, every=2)
    path = write_rrd(rec, tmp_path / "b.rrd", gaussians_every=2, max_gaussians=50, depth=False)
    store = RrdReader(str(path)).store()
    steps, centers = _rows(store, "/world/gaussians/finetuned", "GaussianSplats3D:centers")
    assert steps == [0, 4, 8] and all(len(c) == 50 for c in centers)
    assert "/world/cams/head_camera_agent0/depth" not in set(store.schema().entity_paths())
    with pytest.raises(BadInputError, match="gaussians_every"):
        write_rrd(rec, tmp_path / "c.rrd", gaussians_every=0)
    rec.steps = []
    with pytest.raises(BadInputError, match="no steps"):
        write_rrd(rec, tmp_path / "d.rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.rrd"]
