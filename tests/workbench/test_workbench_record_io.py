import json
import zipfile

import numpy as np
import pytest

from gaudp.errors import BadInputError, CorruptArtifactError
from tests.helpers.records import analytic_record
from workbench.app.record_io import load_record, save_record


def _assert_same(a, b):
    assert (a.task, a.seed, a.success, a.source, a.agent_names) == (
        b.task,
        b.seed,
        b.success,
        b.source,
        b.agent_names,
    )
    assert list(a.cameras) == list(b.cameras)
    for n in a.cameras:
        np.testing.assert_array_equal(a.cameras[n].K, b.cameras[n].K)
        np.testing.assert_array_equal(a.cameras[n].world_from_cam, b.cameras[n].world_from_cam)
    assert a.num_steps == b.num_steps
    for s, t in zip(a.steps, b.steps, strict=True):
        assert (s.step, s.success, s.policy_latency_s, s.info) == (
            t.step,
            t.success,
            t.policy_latency_s,
            t.info,
        )
        for n in s.rgb:
            np.testing.assert_array_equal(s.rgb[n], t.rgb[n])
            np.testing.assert_array_equal(s.depth[n], t.depth[n])
        for f in ("qpos", "action", "predicted_chunk", "gaussians_frame_world_from"):
            x, y = getattr(s, f), getattr(t, f)
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)
        assert (s.gaussians is None) == (t.gaussians is None)
        if s.gaussians is not None:
            for k in s.gaussians:
                np.testing.assert_array_equal(s.gaussians[k], t.gaussians[k])


def test_round_trip_is_exact(tmp_path):
    rec = analytic_record(T=6)
    rec.steps[2].info["tcp_pos"] = np.arange(6.0).reshape(2, 3)
    rec.meta["nested"] = {"list": [1, "two", np.float32(3.5)], "arr": np.ones((2, 2), np.int16)}
    path = save_record(rec, tmp_path / "ep.npz")
    back = load_record(path)
    np.testing.assert_array_equal(back.steps[2].info["tcp_pos"], rec.steps[2].info["tcp_pos"])
    del rec.steps[2].info["tcp_pos"], back.steps[2].info["tcp_pos"]
    _assert_same(rec, back)
    assert back.meta["nested"]["list"] == [1, "two", 3.5]
    assert back.meta["nested"]["arr"].dtype == np.int16
    np.testing.assert_array_equal(
        back.meta["recon"]["gt"]["head_camera_agent0"], rec.meta["recon"]["gt"]["head_camera_agent0"]
    )
    assert [p.name for p in tmp_path.iterdir()] == ["ep.npz"]  # atomic: no temp file left behind


def test_compressed_round_trip(tmp_path):
    rec = analytic_record(T=3)
    _assert_same(rec, load_record(save_record(rec, tmp_path / "c.npz", compress=True)))


def test_bad_files_raise_corrupt_artifact(tmp_path):
    rec = analytic_record(T=3)
    good = save_record(rec, tmp_path / "good.npz")
    data = good.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all" * 10)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    for name in ("trunc.npz", "junk.npz", "other.npz"):
        with pytest.raises(CorruptArtifactError):
            load_record(tmp_path / name)
    # a header naming a newer version, and one naming an array that is missing
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(bytes(arrays["__header__"]).decode())
    for mutate, name in (
        (lambda h: h.update(version=99), "ver.npz"),
        (lambda h: h["steps"][0].update(qpos={"__array__": "nope"}), "missing.npz"),
    ):
        h = json.loads(json.dumps(header))
        mutate(h)
        np.savez(tmp_path / name, **{**arrays, "__header__": np.frombuffer(json.dumps(h).encode(), np.uint8)})
        with pytest.raises(CorruptArtifactError):
            load_record(tmp_path / name)
    # an image whose shape disagrees with its camera
    bad = dict(arrays)
    bad["steps/0/rgb/head_camera_agent0"] = np.zeros((5, 5, 3), np.uint8)
    np.savez(tmp_path / "shape.npz", **bad)
    with pytest.raises(CorruptArtifactError, match="rgb"):
        load_record(tmp_path / "shape.npz")
    assert zipfile.is_zipfile(good)


def test_bad_arguments(tmp_path):
    with pytest.raises(BadInputError, match=".npz"):
        save_record(analytic_record(T=2), tmp_path / "x.rrd")
    with pytest.raises(BadInputError, match="no such file"):
        load_record(tmp_path / "absent.npz")
    rec = analytic_record(T=2)
    rec.meta["bad"] = object()
    with pytest.raises(BadInputError, match="meta/bad"):
        save_record(rec, tmp_path / "y.npz")
