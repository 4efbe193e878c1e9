"""Head distillation (train-recon slim): the trunk is kept, the heads narrow, the gap closes, runs resume."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from gaudp.config import preset
from gaudp.errors import BadInputError, MismatchError
from gaudp.recon.checkpoint import load_checkpoint, save_checkpoint
from gaudp.recon.config import ReconConfig
from gaudp.recon.model import ReconModel
from gaudp.recon.slim import SlimConfig, distill_heads, head_loss, slim_student
from gaudp.recon.train import TrainConfig, compute_loss
from tests.helpers.recon import plane_batch, tiny_model_and_batch


class FixedBatch:
    """The same batch every call: distillation should then overfit it."""

    def __init__(self, batch) -> None:
        self.batch = batch

    def sample(self, batch_size: int, gen: torch.Generator):
        return self.batch


def _teacher(tmp_path, head_channels: int = 16):
    """A tiny teacher whose heads give per-pixel structure (fresh heads are near-constant by design)."""
    torch.manual_seed(0)
    cfg = dataclasses.replace(preset(ReconConfig, "tiny"), head_channels=head_channels)
    model = ReconModel(cfg)
    with torch.no_grad():
        for head in (model.head0, model.head1):
            head.out.weight.normal_(std=0.2)
    return save_checkpoint(tmp_path / "teacher.ckpt", model), model, cfg


def test_student_keeps_the_trunk_and_narrows_the_heads(tmp_path):
    _, teacher, cfg = _teacher(tmp_path)
    student = slim_student(teacher, 8)
    assert student.cfg.head_channels == 8 and student.num_parameters() < teacher.num_parameters()
    ts, ss = teacher.state_dict(), student.state_dict()
    trunk = [k for k in ts if not k.startswith(("head0.", "head1."))]
    assert trunk and all(torch.equal(ts[k], ss[k]) for k in trunk)
    assert ss["head0.skip.weight"].shape[0] == 8 and ts["head0.skip.weight"].shape[0] == 16
    b = plane_batch(cfg, torch.Generator().manual_seed(1))
    with torch.no_grad():
        ft, lt = teacher.features(b.context_rgb, b.context_K)
        fs, ls = student.features(b.context_rgb, b.context_K)
    assert torch.equal(ft, fs) and torch.equal(lt, ls)
    with pytest.raises(BadInputError, match="below the teacher"):
        slim_student(teacher, 16)


def test_distillation_closes_the_gap(tmp_path):
    path, teacher, cfg = _teacher(tmp_path)
    batch = plane_batch(cfg, torch.Generator().manual_seed(1), B=2)
    scfg = dataclasses.replace(preset(SlimConfig, "tiny"), head_channels=8, steps=40, ckpt_every=40, lr=3e-3)
    summary = distill_heads(tmp_path / "run", path, FixedBatch(batch), scfg, progress=False)
    losses = [json.loads(x)["loss"] for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert len(losses) == 40 and sum(losses[-3:]) < 0.5 * sum(losses[:3]), losses
    student = load_checkpoint(summary["final"]).model
    assert student.cfg.head_channels == 8
    with torch.no_grad():  # the checkpoint holds the trained heads: its loss is the run's last
        final, _ = head_loss(teacher, student, batch.context_rgb, batch.context_K)
    assert float(final) < losses[0] * 0.5


def test_distillation_resumes_exactly(tmp_path):
    path, _, cfg = _teacher(tmp_path)
    batch = plane_batch(cfg, torch.Generator().manual_seed(1))
    scfg = dataclasses.replace(preset(SlimConfig, "tiny"), head_channels=8, steps=4, ckpt_every=2)
    distill_heads(tmp_path / "a", path, FixedBatch(batch), scfg, progress=False)
    distill_heads(tmp_path / "b", path, FixedBatch(batch), dataclasses.replace(scfg, steps=2), progress=False)
    distill_heads(tmp_path / "b", path, FixedBatch(batch), scfg, progress=False)
    wa = load_checkpoint(tmp_path / "a" / "final.ckpt").model.state_dict()
    wb = load_checkpoint(tmp_path / "b" / "final.ckpt").model.state_dict()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    with pytest.raises(MismatchError, match="other settings"):
        distill_heads(
            tmp_path / "b", path, FixedBatch(batch), dataclasses.replace(scfg, lr=1e-2), progress=False
        )


def test_ssim_term_enters_the_loss():
    _, model, batch = tiny_model_and_batch()
    base = dataclasses.replace(preset(TrainConfig, "tiny"), lpips_weight=0.0)
    torch.manual_seed(0)
    l0, logs0 = compute_loss(model, batch, base)
    l1, logs1 = compute_loss(model, batch, dataclasses.replace(base, ssim_weight=0.5))
    assert "l_ssim" not in logs0 and 0 < logs1["l_ssim"] < 1
    assert float((l1 - l0).detach()) == pytest.approx(0.5 * logs1["l_ssim"], rel=1e-4)
    l1.backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    with pytest.raises(BadInputError, match="^ssim_weight: "):
        dataclasses.replace(base, ssim_weight=-1.0)


def test_anisotropy_term_enters_the_loss_and_rounds_needles():
    """The penalty counts only aspect ratios above aniso_ratio, and its gradient shrinks the long axis."""
    import math

    _, model, batch = tiny_model_and_batch()
    with torch.no_grad():  # make needles: one scale channel of each head far above the others
        for head in (model.head0, model.head1):
            o = head.out.bias.shape[0] - 10  # opacity, 3 scales, 4 rotation, 3 colour
            head.out.bias[o] += 4.0
    base = dataclasses.replace(preset(TrainConfig, "tiny"), lpips_weight=0.0)
    l0, logs0 = compute_loss(model, batch, base)
    l1, logs1 = compute_loss(model, batch, dataclasses.replace(base, aniso_weight=0.2, aniso_ratio=2.0))
    assert "l_aniso" not in logs0 and logs1["l_aniso"] > 0.3
    assert float((l1 - l0).detach()) == pytest.approx(0.2 * logs1["l_aniso"], rel=1e-4)
    s = model(batch.context_rgb, batch.context_K).meta["scales_uncapped"].detach().log()
    expect = torch.relu(s.max(-1).values - s.min(-1).values - math.log(2.0)).mean()
    assert logs1["l_aniso"] == pytest.approx(float(expect), rel=1e-4)
    _, loose = compute_loss(model, batch, dataclasses.replace(base, aniso_weight=0.2, aniso_ratio=1e6))
    assert loose["l_aniso"] == 0.0
    opt = torch.optim.SGD(model.parameters(), lr=0.05)
    tcfg = dataclasses.replace(base, aniso_weight=1.0, aniso_ratio=2.0)
    for _ in range(5):
        opt.zero_grad()
        loss, logs = compute_loss(model, batch, tcfg)
        loss.backward()
        opt.step()
    assert logs["l_aniso"] < logs1["l_aniso"]
    for bad, flag in (({"aniso_weight": -1.0}, "^aniso_weight: "), ({"aniso_ratio": 0.5}, "^aniso_ratio: ")):
        with pytest.raises(BadInputError, match=flag):
            dataclasses.replace(base, **bad)
