"""Held out by seed: a model's training seeds come from its meta (new seeds, old index records read through
their store, the init's lineage), and compare scores exactly the episodes no model trained on."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from gaudp.config import preset
from gaudp.data.store import Episode, EpisodeStore, StoreSpec
from gaudp.errors import BadInputError, MismatchError
from gaudp.recon.checkpoint import read_meta, save_checkpoint
from gaudp.recon.config import ReconConfig
from gaudp.recon.heldout import heldout_by_seed, lineage, run_lineage, trained_seeds
from gaudp.recon.model import ReconModel
from tests.helpers.paths import ROOT


def _cams(agents: int = 2) -> list[str]:
    return [f"head_camera_agent{i}" for i in range(agents)] + ["head_camera_global"]


def _store(path, seeds, task="ReconFixture", T=3, h=32, w=40, agents=2):
    """A real store of random pictures; cameras 0.2 m apart along x, looking down +z at depth 1 m."""
    cams = _cams(agents)
    spec = StoreSpec(task, "fast", agents, {c: (h, w) for c in cams}, cams[:agents])
    store = EpisodeStore.create_or_open(path, spec)
    K = np.array([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]], np.float32)
    for s in seeds:
        rng = np.random.default_rng(s)
        poses = {}
        for i, c in enumerate(cams):
            p = np.eye(4, dtype=np.float32)
            p[0, 3] = 0.2 * i
            poses[c] = np.repeat(p[None], T, 0)
        store.write_episode(
            Episode(
                seed=s,
                success=True,
                rgb={c: rng.integers(0, 255, (T, h, w, 3), dtype=np.uint8) for c in cams},
                depth={c: np.ones((T, h, w), np.float32) for c in cams},
                K={c: np.repeat(K[None], T, 0) for c in cams},
                world_from_cam=poses,
                qpos=np.zeros((T, agents, 9), np.float32),
                state=np.zeros((T, 8 * agents), np.float32),
                action=np.zeros((T, 8 * agents), np.float32),
            )
        )
    return EpisodeStore.open(path)


def _ckpt(path, **meta):
    save_checkpoint(path, ReconModel(preset(ReconConfig, "tiny")), meta)
    return path


def test_new_meta_seeds_pick_every_unseen_episode(tmp_path):
    store = _store(tmp_path / "s", [0, 1, 5000, 5001])
    meta = {"stage": "finetune", "trained_seeds": {"ReconFixture": [0, 1, 2]}, "trained_unresolved": []}
    seeds = trained_seeds(meta, "b", "ckpt")
    assert seeds == {"ReconFixture": {0, 1, 2}}
    assert heldout_by_seed(store, [seeds, {}]) == [2, 3]
    # another task's seeds say nothing about this store
    assert heldout_by_seed(store, [{"PlaceFood-rf": {0, 1, 5000, 5001}}]) == [0, 1, 2, 3]


def test_old_meta_indices_are_read_through_their_store(tmp_path):
    _store(tmp_path / "train", [10, 11, 12])
    old = {
        "stage": "finetune",
        "data": str(tmp_path / "train"),
        "train_episodes": [0, 2],
        "heldout_episodes": [1],
    }
    assert trained_seeds(old, "b", "ckpt") == {"ReconFixture": {10, 12}}
    other = _store(tmp_path / "other", [12, 11, 10, 13])  # same seeds in another order, plus a new one
    assert heldout_by_seed(other, [trained_seeds(old, "b", "ckpt")]) == [1, 3]


def test_old_meta_whose_store_moved_needs_train_data(tmp_path):
    _store(tmp_path / "copy", [10, 11, 12])
    old = {"stage": "finetune", "data": str(tmp_path / "gone"), "train_episodes": [0, 1]}
    with pytest.raises(MismatchError, match=r"2 training episodes as indices into .*gone") as e:
        trained_seeds(old, "b", "ckpt")
    assert e.value.field == "train_data"
    assert trained_seeds(old, "b", "ckpt", train_data=tmp_path / "copy") == {"ReconFixture": {10, 11}}
    # a store too small for the recorded indices is not that store
    _store(tmp_path / "small", [10])
    with pytest.raises(MismatchError):
        trained_seeds(old, "b", "ckpt", train_data=tmp_path / "small")


def test_pretrain_trained_on_nothing_and_a_recordless_finetune_is_refused():
    assert trained_seeds({"stage": "pretrain", "scenes": "x"}, "a", "p") == {}
    with pytest.raises(MismatchError, match="records no training episodes") as e:
        trained_seeds({"stage": "finetune"}, "b", "f")
    assert e.value.field == "b"


def test_lineage_adds_the_init_on_disk_and_new_runs_record_it(tmp_path):
    _store(tmp_path / "train", [20, 21, 22, 23])
    parent = _ckpt(
        tmp_path / "parent.ckpt", stage="finetune", data=str(tmp_path / "train"), train_episodes=[0, 1]
    )
    child = {"stage": "finetune", "data": str(tmp_path / "train"), "train_episodes": [2], "init": str(parent)}
    assert trained_seeds(child, "b", "c") == {"ReconFixture": {20, 21, 22}}
    # an ancestor no longer on disk adds nothing
    assert trained_seeds({**child, "init": str(tmp_path / "missing.ckpt")}, "b", "c") == {
        "ReconFixture": {22}
    }
    # a run from `parent` on another task records both, JSON-ready
    rec = json.loads(json.dumps(run_lineage(read_meta(parent), str(parent), {"PlaceFood-rf": [3, 1]})))
    assert rec == {
        "trained_seeds": {"PlaceFood-rf": [1, 3], "ReconFixture": [20, 21]},
        "trained_unresolved": [],
    }
    # an init whose store is gone is kept unresolved, and read later through a copy
    gone = {"stage": "finetune", "data": str(tmp_path / "gone"), "train_episodes": [0, 3]}
    rec = run_lineage(gone, "old.ckpt", {"PlaceFood-rf": [7]})
    assert rec["trained_unresolved"][0]["train_episodes"] == [0, 3]
    assert lineage(rec, "new.ckpt", train_data=tmp_path / "train").seeds == {
        "PlaceFood-rf": {7},
        "ReconFixture": {20, 23},
    }


def test_shipped_metas_read():
    pre = read_meta(ROOT / "checkpoints" / "recon_pretrain_cpu")
    assert trained_seeds(pre, "a", "recon_pretrain_cpu") == {}
    slim = read_meta(ROOT / "checkpoints" / "recon_slim_cpu")
    seeds = trained_seeds(slim, "b", "recon_slim_cpu")["LiftBarrier-rf"]
    assert seeds == set(range(50)) - {2, 4, 18, 23, 36}  # the five episodes its table held out
    # the same meta as its index record alone, with the store gone: the record waits for train_data
    old = {k: v for k, v in slim.items() if not k.startswith("trained_")}
    got = lineage({**old, "data": "/nonexistent/LiftBarrier-rf_fast"}, "recon_slim_cpu")
    assert got.seeds == {} and len(got.unresolved) == 1 and len(got.unresolved[0]["train_episodes"]) == 45


def test_compare_scores_the_fresh_seed_store_and_refuses_a_fully_trained_one(tmp_path):
    from gaudp.recon.compare import compare

    fresh = _store(tmp_path / "fresh", [5000, 5001], T=4)
    a = _ckpt(tmp_path / "a.ckpt", stage="pretrain")
    b = _ckpt(
        tmp_path / "b.ckpt",
        stage="finetune",
        data=str(tmp_path / "elsewhere"),
        train_episodes=[0, 1],
        trained_seeds={"ReconFixture": [0, 1]},
        trained_unresolved=[],
    )
    res = compare(
        a, b, fresh.path, tmp_path / "cmp", frames_per_episode=2, device="cpu", images=1, novel_view=False
    )
    assert res["episodes"] == [0, 1] and res["episode_seeds"] == [5000, 5001] and res["frames"] == 4
    assert res["format"] == 3 and res["global_view"]["camera"] == "head_camera_global"
    assert res["novel_view"] == {"available": False, "reason": "skipped (novel_view off)"}
    for name in ("a", "b"):
        row = res["table"][name]
        assert all(math.isfinite(row[f"psnr_{v}"]) for v in ("ref", "global"))
        assert row["psnr_novel"] is None and row["ssim_novel"] is None
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert "global camera" in md and "Novel camera unavailable" in md
    trained = _store(tmp_path / "trained", [0, 1])
    with pytest.raises(BadInputError, match=r"none of its 2 episode\(s\) is held out.*\(0\.\.1\)") as e:
        compare(a, b, trained.path, tmp_path / "cmp2", device="cpu")
    assert e.value.field == "data"


def test_export_writes_the_seeds_while_the_training_store_is_there(tmp_path):
    from gaudp.export import export_recon

    _store(tmp_path / "train", [30, 31, 32])
    src = _ckpt(tmp_path / "ft.ckpt", stage="finetune", data=str(tmp_path / "train"), train_episodes=[0, 2])
    meta = read_meta(export_recon(src, tmp_path / "export"))
    assert meta["trained_seeds"] == {"ReconFixture": [30, 32]} and meta["trained_unresolved"] == []
    assert meta["train_episodes"] == [0, 2]  # the old record stays beside it


def test_compare_reconstructs_from_every_agent_camera(tmp_path):
    """A 3-arm store: all three agent views go in and are scored, as the policy's reconstructor sees them."""
    from PIL import Image

    from gaudp.recon.compare import compare

    h = 32
    fresh = _store(tmp_path / "fresh", [5000], T=4, h=h, agents=3)
    a = _ckpt(tmp_path / "a.ckpt", stage="pretrain")
    res = compare(a, a, fresh.path, tmp_path / "cmp", frames_per_episode=1, device="cpu", novel_view=False)
    assert res["reference_views"] == _cams(3)[:3]
    per_frame = res["per_frame"]["a"][0]
    assert math.isfinite(per_frame["psnr_ref"]) and math.isfinite(per_frame["psnr_global"])
    rows = 3 + 1  # three references and the global camera
    sample = Image.open(tmp_path / "cmp" / "images" / "sample_00.png")
    assert sample.height == 3 * (rows * h + (rows - 1) * 2)


def test_compare_refuses_a_model_that_takes_fewer_views_than_the_store_has(tmp_path):
    from gaudp.recon.compare import compare

    fresh = _store(tmp_path / "fresh", [5000], T=4, agents=3)
    a = _ckpt(tmp_path / "a.ckpt", stage="pretrain")
    two_views = tmp_path / "b.ckpt"
    cfg = dataclasses.replace(preset(ReconConfig, "tiny"), max_views=2)
    save_checkpoint(two_views, ReconModel(cfg), {"stage": "pretrain"})
    with pytest.raises(MismatchError, match=r"--b takes 2\.\.2 views; the store has 3 agent cameras"):
        compare(a, two_views, fresh.path, tmp_path / "cmp", device="cpu", novel_view=False)
