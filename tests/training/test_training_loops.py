"""The three loops on the shared run pieces: a run dir laid out and spelled as runs in progress are (policy:
checkpoints/step_XXXXXXXX/ + latest.json, reconstructor and slim: step_XXXXXXX.ckpt/ + latest, with the
renamed config fields under their saved names and a metrics line torn by a kill) resumes, and ends exactly
where the uninterrupted run does; a NaN loss stops a reconstructor run naming the step and its checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from gaudp.config import preset
from gaudp.recon.config import ReconConfig
from gaudp.recon.data import ReconBatch
from gaudp.training import TrainingDivergedError
from tests.helpers.policy import make_batch

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _tear_metrics(path: Path, keep_steps: int) -> None:
    """What a kill mid-append leaves: complete lines up to `keep_steps`, then half of the next one."""
    lines = path.read_text().splitlines()
    path.write_text(
        "".join(ln + "\n" for ln in lines[:keep_steps]) + lines[keep_steps][: len(lines[keep_steps]) // 2]
    )


def _metrics(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


# ---------------------------------------------------------------------------------------------- policy
class _Windows(torch.utils.data.Dataset):
    def __init__(self, cfg, n=16):
        batch = make_batch(cfg, n, 0)
        self.items = [{k: v[i] for k, v in batch.items()} for i in range(n)]

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


def _policy(seed: int):
    from gaudp.policy import build_policy, make_policy_config

    torch.manual_seed(seed)
    return build_policy(make_policy_config("dp", "tiny", 2))


def test_policy_run_in_the_saved_layout_resumes_exactly(tmp_path):
    from gaudp.policy.trainer import TrainConfig, train

    tcfg = dataclasses.replace(preset(TrainConfig, "tiny"), steps=8, ckpt_every=4, keep_checkpoints=3)
    data = _Windows(_policy(0).cfg)
    full = train(_policy(0), data, tcfg, tmp_path / "a", seed=3, device="cpu", progress=False)
    a = tmp_path / "a"
    # what this code writes is the layout runs in progress have
    assert sorted(p.name for p in (a / "checkpoints").iterdir()) == [
        "latest.json",
        "step_00000004",
        "step_00000008",
    ]
    assert json.loads((a / "checkpoints" / "latest.json").read_text()) == {"dir": "step_00000008", "step": 8}

    # a run in progress: killed during step 7, its latest checkpoint step 4, spelled as saved runs are
    b = tmp_path / "b"
    shutil.copytree(a, b)
    shutil.rmtree(b / "checkpoints" / "step_00000008")
    (b / "checkpoints" / "latest.json").write_text(
        json.dumps({"dir": "step_00000004", "step": 4}, indent=2) + "\n"
    )
    (b / "summary.json").unlink()
    config = json.loads((b / "config.json").read_text())
    t = config["train"]
    t["max_steps"], t["checkpoint_every"] = t.pop("steps"), t.pop("ckpt_every")
    (b / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    state_path = b / "checkpoints" / "step_00000004" / "train_state.pt"
    state = torch.load(state_path, weights_only=False)
    st = state["train_config"]
    st["max_steps"], st["checkpoint_every"] = st.pop("steps"), st.pop("ckpt_every")
    torch.save(state, state_path)
    _tear_metrics(b / "metrics.jsonl", keep_steps=6)

    resumed = train(
        _policy(99), data, tcfg, b, seed=3, device="cpu", progress=False
    )  # fresh weights: all from disk
    assert resumed.step == 8 and resumed.checkpoint == b / "checkpoints" / "step_00000008"
    for f in ("model.safetensors", "ema.safetensors"):
        wa, wb = load_file(full.checkpoint / f), load_file(resumed.checkpoint / f)
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa), f
    assert [(r["step"], r["loss"], r["lr"]) for r in _metrics(a)] == [
        (r["step"], r["loss"], r["lr"]) for r in _metrics(b)
    ]
    assert json.loads((b / "config.json").read_text())["train"]["steps"] == 8  # rewritten in the one spelling
    # each step records the threads it held and the CPU seconds it used: the compute ledger's core-hours
    assert {r["threads"] for r in _metrics(a)} == {torch.get_num_threads()}
    assert all(0 < r["step_cpu_s"] <= 2 * torch.get_num_threads() * r["step_time_s"] for r in _metrics(a))


class _SlowWindows(_Windows):
    """Windows whose fetch burns `burn_s` CPU seconds each: what decoding a store's frames costs."""

    burn_s = 0.1  # four a batch: 0.4 s, three times a tiny step's own CPU time

    def __getitem__(self, i):
        import time

        t0 = time.process_time()
        while time.process_time() - t0 < self.burn_s:
            pass
        return self.items[i]


def test_policy_step_times_count_fetching_the_batch(tmp_path):
    """The ledger's core-hours are the summed step CPU seconds: a step's clocks include fetching its batch
    (with no loader workers, the training process decodes it), else slow data would be free."""
    import statistics

    from gaudp.policy.trainer import TrainConfig, train

    tcfg = TrainConfig(steps=4, batch_size=4, lr=1e-3, warmup_steps=1, ckpt_every=4, num_workers=0)
    cpu_s = {}
    for name, kind in (("fast", _Windows), ("slow", _SlowWindows)):
        policy = _policy(0)
        train(policy, kind(policy.cfg, n=8), tcfg, tmp_path / name, seed=0, device="cpu", progress=False)
        cpu_s[name] = statistics.median(r["step_cpu_s"] for r in _metrics(tmp_path / name))
    fetch_s = tcfg.batch_size * _SlowWindows.burn_s  # what each slow batch's fetch burns
    # the slow steps' clocks hold their fetch; the gap to the fast steps is looser, since a step's own CPU time
    # (idle threads spinning, a busy machine descheduling them) varies by a fraction of the fetch between runs
    assert cpu_s["slow"] >= 0.95 * fetch_s and cpu_s["slow"] - cpu_s["fast"] >= 0.5 * fetch_s, cpu_s


# ----------------------------------------------------------------------------------------- reconstructor
class _Views:
    """Two random views per sample (context = render views), drawn from the trainer's generator, so a
    resumed run must restore it to see the same batches. `nan_from`: the sample call whose targets are NaN."""

    def __init__(self, cfg: ReconConfig, nan_from: int | None = None) -> None:
        self.cfg, self.nan_from, self.calls = cfg, nan_from, 0

    def sample(self, batch_size: int, gen: torch.Generator) -> ReconBatch:
        self.calls += 1
        B, V, H, W = batch_size, 2, self.cfg.image_height, self.cfg.image_width
        rgb = torch.rand(B, V, 3, H, W, generator=gen)  # (B, V, 3, H, W)
        K = torch.tensor([[30.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]]).expand(B, V, 3, 3)
        poses = torch.eye(4).repeat(B, V, 1, 1)  # (B, V, 4, 4) cam0_from_cam
        poses[:, 1, 0, 3] = 0.1
        depth = torch.full((B, V, H, W), 1.0)
        target = rgb.clone()
        if self.nan_from is not None and self.calls >= self.nan_from:
            target[:] = float("nan")
        return ReconBatch(rgb, K, target, depth, K, poses, poses, 0)


def _recon_cfg():
    from gaudp.recon.train import TrainConfig

    return preset(ReconConfig, "tiny"), dataclasses.replace(
        preset(TrainConfig, "tiny"), steps=4, ckpt_every=2, batch_size=1
    )


def _recon_weights(path: Path) -> dict:
    from gaudp.recon.checkpoint import load_checkpoint

    return load_checkpoint(path).model.state_dict()


def _as_in_progress(a: Path, b: Path, step: int) -> None:
    """Copy finished run `a` to `b` as it was while running: latest = the `step` checkpoint, the step after
    it torn in metrics.jsonl, no later checkpoint, final.ckpt or summary."""
    shutil.copytree(a, b)
    for p in b.glob("step_*.ckpt"):
        if p.name != f"step_{step:07d}.ckpt":
            shutil.rmtree(p)
    shutil.rmtree(b / "final.ckpt")
    (b / "summary.json").unlink()
    (b / "latest").write_text(f"step_{step:07d}.ckpt\n")
    _tear_metrics(b / "metrics.jsonl", keep_steps=step + 1)


def test_recon_run_in_the_saved_layout_resumes_exactly(tmp_path):
    from gaudp.recon.train import train

    cfg, tcfg = _recon_cfg()
    a, b = tmp_path / "a", tmp_path / "b"
    torch.manual_seed(0)
    train(a, tcfg, _Views(cfg), model_cfg=cfg, device="cpu", progress=False)
    assert sorted(p.name for p in a.glob("step_*")) == ["step_0000002.ckpt", "step_0000004.ckpt"]
    assert (a / "latest").read_text() == "step_0000004.ckpt\n"
    # the tiny preset warms up over 5 steps at lr 2e-4: the lr logged after step s is 2e-4 * (s + 1) / 6
    assert [r["lr"] for r in _metrics(a)] == pytest.approx([2e-4 * k / 6 for k in (2, 3, 4, 5)])

    _as_in_progress(a, b, step=2)
    meta_path = b / "step_0000002.ckpt" / "config.json"
    meta = json.loads(meta_path.read_text())
    meta["train"]["grad_clip"] = meta["train"].pop("grad_clip_norm")  # as saved checkpoints spell it
    meta_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    torch.manual_seed(0)
    train(b, tcfg, _Views(cfg), model_cfg=cfg, device="cpu", progress=False)
    wa, wb = _recon_weights(a / "final.ckpt"), _recon_weights(b / "final.ckpt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert [(r["step"], r["loss"], r["lr"]) for r in _metrics(a)] == [
        (r["step"], r["loss"], r["lr"]) for r in _metrics(b)
    ]


def test_slim_run_in_the_saved_layout_resumes_exactly(tmp_path):
    from gaudp.recon.checkpoint import save_checkpoint
    from gaudp.recon.model import ReconModel
    from gaudp.recon.slim import SlimConfig, distill_heads

    cfg = preset(ReconConfig, "tiny")
    torch.manual_seed(0)
    teacher = save_checkpoint(tmp_path / "teacher.ckpt", ReconModel(cfg))
    scfg = dataclasses.replace(
        preset(SlimConfig, "tiny"), head_channels=8, steps=4, ckpt_every=2, batch_size=1
    )
    a, b = tmp_path / "a", tmp_path / "b"
    torch.manual_seed(0)
    distill_heads(a, teacher, _Views(cfg), scfg, device="cpu", progress=False)
    _as_in_progress(a, b, step=2)
    torch.manual_seed(0)
    distill_heads(b, teacher, _Views(cfg), scfg, device="cpu", progress=False)
    wa, wb = _recon_weights(a / "final.ckpt"), _recon_weights(b / "final.ckpt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert [(r["step"], r["loss"]) for r in _metrics(a)] == [(r["step"], r["loss"]) for r in _metrics(b)]


def test_recon_nan_loss_stops_naming_the_step_and_keeps_the_checkpoint(tmp_path):
    from gaudp.recon.checkpoint import load_checkpoint
    from gaudp.recon.train import train

    cfg, tcfg = _recon_cfg()
    run = tmp_path / "run"
    with pytest.raises(TrainingDivergedError, match=r"at step 3; .*step_0000002\.ckpt is intact"):
        train(run, tcfg, _Views(cfg, nan_from=3), model_cfg=cfg, device="cpu", progress=False)
    assert (run / "latest").read_text() == "step_0000002.ckpt\n"
    assert [r["step"] for r in _metrics(run)] == [1, 2]
    assert load_checkpoint(run, with_state=True).state["step"] == 2
