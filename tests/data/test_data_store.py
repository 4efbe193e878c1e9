"""Episode store: exact round trip, atomic commit, refusal of mismatched / corrupt / too-new stores."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from gaudp.data.store import FORMAT_VERSION, MANIFEST, Episode, EpisodeStore, StoreSpec
from gaudp.errors import BadInputError, CorruptArtifactError, GaudpError, MismatchError

CAMS = {"head_camera_agent0": (12, 16), "head_camera_agent1": (12, 16), "head_camera_global": (10, 14)}


def make_spec(task: str = "TwoRobotsStackCube-rf", profile: str = "fast") -> StoreSpec:
    return StoreSpec(task, profile, 2, CAMS, ["head_camera_agent0", "head_camera_agent1"])


def make_episode(seed: int, T: int = 7, success: bool = True) -> Episode:
    rng = np.random.default_rng(seed)
    return Episode(
        seed=seed,
        success=success,
        rgb={c: rng.integers(0, 256, (T, h, w, 3), dtype=np.uint8) for c, (h, w) in CAMS.items()},
        depth={c: rng.uniform(0.1, 3.0, (T, h, w)).astype(np.float32) for c, (h, w) in CAMS.items()},
        K={
            c: np.tile(np.array([[10.0, 0, w / 2], [0, 10.0, h / 2], [0, 0, 1]], np.float32), (T, 1, 1))
            for c, (h, w) in CAMS.items()
        },
        world_from_cam={
            c: np.tile(np.eye(4, dtype=np.float32), (T, 1, 1)) + rng.normal(size=(T, 4, 4)).astype(np.float32)
            for c in CAMS
        },
        qpos=rng.normal(size=(T, 2, 9)).astype(np.float32),
        state=rng.normal(size=(T, 16)).astype(np.float32),
        action=rng.normal(size=(T, 16)).astype(np.float32),
        meta={"timings": {"plan_s": 0.5}},
    )


def test_two_episode_store_round_trip_exact(tmp_path: Path) -> None:
    path = tmp_path / "s"
    store = EpisodeStore.create_or_open(path, make_spec())
    eps = [make_episode(3, T=7), make_episode(5, T=11)]
    for ep in eps:
        assert store.write_episode(ep)
    assert not store.write_episode(make_episode(3))  # same seed twice is not a second episode
    reopened = EpisodeStore.open(path)
    assert len(reopened) == 2
    reopened.verify()
    for i, ep in enumerate(eps):
        back = reopened.read_episode(i)
        assert back.seed == ep.seed and back.success == ep.success and back.length == ep.length
        a, b = ep.arrays(), back.arrays()
        assert set(a) == set(b)
        for k in a:
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
        meta = reopened.episode_meta(i)
        assert meta["task"] == "TwoRobotsStackCube-rf" and meta["profile"] == "fast"
        assert meta["format_version"] == FORMAT_VERSION and "numpy" in meta["package_versions"]
    s = reopened.summary()
    assert s["episodes"] == 2 and s["steps"] == 18 and s["success"] == 2
    assert s["cameras"]["head_camera_global"] == "14x10"


def test_max_episodes_and_failures(tmp_path: Path) -> None:
    store = EpisodeStore.create_or_open(tmp_path / "s", make_spec())
    assert store.write_episode(make_episode(0), max_episodes=1)
    assert not store.write_episode(make_episode(1), max_episodes=1)
    store.record_failure(2, reason="expert failed", length=30)
    assert EpisodeStore.open(tmp_path / "s").tried_seeds() == {0, 2}
    assert len(EpisodeStore.open(tmp_path / "s")) == 1
    assert not list((tmp_path / "s" / "tmp").iterdir())


def test_leftovers_invisible_then_cleaned(tmp_path: Path) -> None:
    path = tmp_path / "s"
    store = EpisodeStore.create_or_open(path, make_spec())
    store.write_episode(make_episode(0))
    # what a writer killed mid-episode or between rename and manifest update leaves behind
    (path / "tmp" / "ep_0000009.123.abc").mkdir(parents=True)
    (path / "tmp" / "ep_0000009.123.abc" / "zarr.json").write_text("{")
    (path / "episodes" / "ep_0000004").mkdir()
    assert len(EpisodeStore.open(path)) == 1
    removed = store.clean()
    assert len(removed) == 2 and sorted(os.listdir(path / "episodes")) == ["ep_0000000"]
    assert len(EpisodeStore.open(path)) == 1


def test_mismatched_spec_refused_and_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "s"
    EpisodeStore.create_or_open(path, make_spec()).write_episode(make_episode(0))
    before = (path / MANIFEST).read_bytes()
    with pytest.raises(MismatchError, match="task"):
        EpisodeStore.create_or_open(path, make_spec(task="LiftBarrier-rf"))
    with pytest.raises(MismatchError, match="profile"):
        EpisodeStore.create_or_open(path, make_spec(profile="paper"))
    assert (path / MANIFEST).read_bytes() == before
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "a.txt").write_text("x")
    with pytest.raises(BadInputError, match="not empty"):
        EpisodeStore.create_or_open(tmp_path / "junk", make_spec())


def test_corrupt_truncated_and_newer_stores_give_one_line_errors(tmp_path: Path) -> None:
    path = tmp_path / "s"
    store = EpisodeStore.create_or_open(path, make_spec())
    store.write_episode(make_episode(0))
    chunk = max(
        (
            p
            for p in (path / "episodes" / "ep_0000000" / "rgb").rglob("*")
            if p.is_file() and p.name != "zarr.json"
        ),
        key=lambda p: p.stat().st_size,
    )
    data = chunk.read_bytes()
    chunk.write_bytes(data[: len(data) // 2])  # truncated chunk
    with pytest.raises(CorruptArtifactError) as ei:
        EpisodeStore.open(path).verify()
    assert "\n" not in str(ei.value) and "rgb" in str(ei.value)
    chunk.unlink()  # a missing chunk would otherwise read back as zeros
    with pytest.raises(CorruptArtifactError, match="missing"):
        EpisodeStore.open(path).read_episode(0)

    m = json.loads((path / MANIFEST).read_text())
    (path / MANIFEST).write_text(json.dumps(m)[:40])
    with pytest.raises(CorruptArtifactError, match="JSON"):
        EpisodeStore.open(path)
    m["format_version"] = FORMAT_VERSION + 1
    (path / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(MismatchError, match="newer"):
        EpisodeStore.open(path)
    m["format_version"] = FORMAT_VERSION
    m["episodes"].append({"name": "ep_0000077", "seed": 77, "success": True, "length": 3})
    (path / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(GaudpError, match="missing"):
        EpisodeStore.create_or_open(path, make_spec())


def test_bad_episode_shape_rejected(tmp_path: Path) -> None:
    store = EpisodeStore.create_or_open(tmp_path / "s", make_spec())
    ep = make_episode(0)
    ep.action = ep.action[:, :8]
    with pytest.raises(BadInputError, match="action"):
        store.write_episode(ep)
    assert len(EpisodeStore.open(tmp_path / "s")) == 0
