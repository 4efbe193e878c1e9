"""A GauDP checkpoint is only read as the variant whose dispatch frame it was trained in."""

import json

import pytest

from gaudp.errors import MismatchError
from gaudp.policy import build_policy, make_policy_config
from gaudp.policy.checkpoint import load_policy, make_meta, policy_state, save_checkpoint
from tests.helpers.policy import tiny_reconstructor


def _saved(tmp_path, ablation="none"):
    policy = build_policy(make_policy_config("gaudp", "tiny", 2, ablation), tiny_reconstructor())
    meta = make_meta(policy, task="LiftBarrier-rf")
    return save_checkpoint(tmp_path / "ck", policy, meta, tensors=policy_state(policy)), meta


def _rewrite(ck, **changes):
    meta = json.loads((ck / "meta.json").read_text())
    for k, v in changes.items():
        if v is None:
            meta.pop(k, None)
        else:
            meta[k] = v
    if "ablation" in changes:
        meta["config"]["ablation"] = changes["ablation"]
    (ck / "meta.json").write_text(json.dumps(meta))


def test_meta_records_the_dispatch_frame(tmp_path):
    ck, meta = _saved(tmp_path)
    assert meta["dispatch_frame"] == "agent"
    policy, _ = load_policy(ck, reconstructor=tiny_reconstructor())
    assert policy.cfg.variant.frame == "agent"


def test_a_format1_gaudp_is_the_view0_frame_variant(tmp_path):
    ck, _ = _saved(tmp_path)
    _rewrite(ck, format_version=1, dispatch_frame=None)  # format 1 always dispatched in view 0's frame
    with pytest.raises(MismatchError, match="cam0"):
        load_policy(ck, reconstructor=tiny_reconstructor())
    _rewrite(ck, ablation="unify_coords")
    policy, _ = load_policy(ck, reconstructor=tiny_reconstructor())
    assert policy.cfg.variant.frame == "cam0" and policy.cfg.ablation == "unify_coords"


def test_a_recorded_frame_must_match_the_variant(tmp_path):
    ck, _ = _saved(tmp_path, "unify_coords")
    _rewrite(ck, dispatch_frame="agent")
    with pytest.raises(MismatchError, match="dispatched"):
        load_policy(ck, reconstructor=tiny_reconstructor())
