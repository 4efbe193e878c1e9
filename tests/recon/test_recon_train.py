"""Training: the loss falls when overfitting one batch; a resumed run equals an uninterrupted one."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from gaudp.config import preset
from gaudp.errors import MismatchError
from gaudp.recon.checkpoint import load_checkpoint
from gaudp.recon.config import ReconConfig
from gaudp.recon.train import TrainConfig, compute_loss, train
from tests.helpers.recon import RandomBatches, plane_batch, tiny_model_and_batch


def test_loss_decreases_when_overfitting_one_batch():
    _, model, batch = tiny_model_and_batch()
    tcfg = dataclasses.replace(preset(TrainConfig, "tiny"), alpha_depth=0.1)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(30):
        loss, logs = compute_loss(model, batch, tcfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(logs["l_rgb"])
    assert np.mean(losses[-3:]) < 0.6 * np.mean(losses[:3]), losses


def _weights(path):
    return load_checkpoint(path).model.state_dict()


def test_resume_is_exact(tmp_path):
    cfg = preset(ReconConfig, "tiny")
    tcfg = dataclasses.replace(preset(TrainConfig, "tiny"), steps=4, ckpt_every=2, batch_size=1)
    torch.manual_seed(0)
    train(tmp_path / "a", tcfg, RandomBatches(cfg), model_cfg=cfg, progress=False)
    torch.manual_seed(0)
    train(
        tmp_path / "b", dataclasses.replace(tcfg, steps=2), RandomBatches(cfg), model_cfg=cfg, progress=False
    )
    # a killed run may have logged past its last checkpoint: those lines must be dropped on resume
    with open(tmp_path / "b" / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"step": 3, "loss": -1.0}) + "\n")
    train(tmp_path / "b", tcfg, RandomBatches(cfg), model_cfg=cfg, progress=False)
    wa, wb = _weights(tmp_path / "a" / "final.ckpt"), _weights(tmp_path / "b" / "final.ckpt")
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    la = [json.loads(x)["loss"] for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    lb = [json.loads(x)["loss"] for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert la == lb and len(la) == 4
    state = load_checkpoint(tmp_path / "b", with_state=True).state
    assert state["step"] == 4 and "optimizer" in state
    with pytest.raises(MismatchError, match="other training settings"):
        train(
            tmp_path / "b",
            dataclasses.replace(tcfg, lr=1e-3),
            RandomBatches(cfg),
            model_cfg=cfg,
            progress=False,
        )


def test_select_render_keeps_a_heldout_view():
    cfg = preset(ReconConfig, "tiny")
    b = plane_batch(cfg, torch.Generator().manual_seed(2), B=3, V=2, R=5)
    s = b.select_render(2, torch.Generator().manual_seed(0))
    assert s.render_rgb.shape[:2] == (3, 2) and s.num_heldout >= 1
    for i in range(3):  # every kept view is one of the originals, with its own pose
        for j in range(2):
            match = [r for r in range(5) if torch.equal(b.render_rgb[i, r], s.render_rgb[i, j])]
            assert match and torch.equal(b.render_cam0_from_cam[i, match[0]], s.render_cam0_from_cam[i, j])
        assert not torch.equal(s.render_rgb[i, -1], b.render_rgb[i, 0])  # last is held out (not view 0)
    assert b.select_render(0, torch.Generator()) is b
