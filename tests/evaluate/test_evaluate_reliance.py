"""Input reliance: an input the network cannot read moves no action; the others do; bad flags are one line."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from gaudp.errors import BadInputError
from gaudp.evaluate.reliance import input_reliance
from gaudp.evaluate.tables import write_tables
from gaudp.policy.checkpoint import load_policy
from gaudp.policy.run import train_from_store
from tests.helpers.cli import invoke
from tests.helpers.store import synthetic_store

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _run(tmp_path, kind: str, **kw):
    store = tmp_path / "store"
    if not store.exists():
        synthetic_store(store, T=12, episodes=3)
    out = tmp_path / f"run_{kind}"
    train_from_store(
        kind,
        "LiftBarrier-rf",
        store,
        preset_name="tiny",
        device="cpu",
        out=out,
        steps=2,
        progress=False,
        **kw,
    )
    return store, out


def test_grids_the_fusion_cannot_pass_move_no_action_and_images_and_state_do(tmp_path):
    """A GauDP's grids move its actions; with its pixel fusion's output weights zeroed the fusion adds only a
    constant to each image, so swapping its grids changes nothing, to the last bit, while its images and
    state still steer the actions and a new noise seed moves them too."""
    from gaudp.config import preset
    from gaudp.recon.checkpoint import save_checkpoint
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel

    torch.manual_seed(0)
    recon = save_checkpoint(tmp_path / "recon" / "final.ckpt", ReconModel(preset(ReconConfig, "tiny")))
    store, run = _run(tmp_path, "gaudp", recon=recon)
    policy, _ = load_policy(run)
    live = input_reliance(policy, store, windows=4, inference_steps=4)
    assert live.inputs_rad["Gaussian grids"] > 0  # the swap reaches the network while the fusion passes it
    with torch.no_grad():
        policy.encoder.prefuse.net[2].weight.zero_()
    r = input_reliance(policy, store, windows=4, inference_steps=4)
    assert list(r.inputs_rad) == ["images", "state", "Gaussian grids"]
    assert r.inputs_rad["Gaussian grids"] == 0.0 and r.ratio["Gaussian grids"] == 0.0
    assert r.inputs_rad["images"] > 0 and r.inputs_rad["state"] > 0 and r.noise_rad > 0


def test_a_dense_head_has_no_noise_to_compare_with_and_the_cli_writes_the_numbers(tmp_path):
    store, run = _run(tmp_path, "dense2d")
    out = tmp_path / "reliance.json"
    res = invoke(["reliance", "--ckpt", str(run), "--data", str(store), "--windows", "4", "--out", str(out)])
    assert res.exit_code == 0, res.output
    r = json.loads(out.read_text())
    assert r["noise_rad"] == 0.0 and r["ratio"] == {"images": None, "state": None}
    assert r["inputs_rad"]["images"] > 0 and "images" in res.output
    (tmp_path / "results").mkdir()
    shutil.copyfile(out, tmp_path / "results" / "reliance_LiftBarrier-rf_dense2d.json")
    md = write_tables(tmp_path / "results")["text"]
    section = md[md.index("### What each policy reads") :]
    assert "| LiftBarrier-rf | 2D Dense Policy | - | 0.0000 | " in section and "Gaussian grids" not in section
    policy, _ = load_policy(run)
    with pytest.raises(BadInputError, match="windows"):
        input_reliance(policy, store, windows=1)
    with pytest.raises(BadInputError, match="fewer than 100000"):
        input_reliance(policy, store, windows=100_000)
