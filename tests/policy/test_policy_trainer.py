"""Trainer: run dir layout, checkpoint round trip, exact resume, NaN stop, mismatch errors, 2-process DDP."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import socket
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from gaudp.config import preset
from gaudp.errors import CorruptArtifactError, MismatchError
from gaudp.policy import build_policy, make_policy_config
from gaudp.policy.checkpoint import load_policy, resolve_checkpoint
from gaudp.policy.trainer import TrainConfig, TrainingDivergedError, train
from gaudp.types import OBS_STATE
from tests.helpers.policy import make_batch, tiny_reconstructor


class ListDataset(torch.utils.data.Dataset):
    def __init__(self, cfg, n=16, seed=0, depth=False):
        batch = make_batch(cfg, n, seed, depth=depth)
        self.items = [{k: v[i] for k, v in batch.items()} for i in range(n)]

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


def _setup(kind="dp", seed=0):
    torch.manual_seed(seed)
    cfg = make_policy_config(kind, "tiny", 2)
    policy = build_policy(cfg, tiny_reconstructor() if kind == "gaudp" else None)
    tcfg = dataclasses.replace(
        preset(TrainConfig, "tiny"), max_steps=8, checkpoint_every=4, keep_checkpoints=3
    )
    return cfg, policy, tcfg


def _train_four_steps(out):
    """A fresh tiny DP trained 4 steps into `out` (one checkpoint, step 4): where the NaN and DDP tests start."""
    cfg, policy, tcfg = _setup("dp")
    train(
        policy,
        ListDataset(cfg),
        dataclasses.replace(tcfg, max_steps=4),
        out,
        seed=0,
        device="cpu",
        progress=False,
    )
    return cfg, tcfg


def test_train_writes_run_dir_and_loads_back(tmp_path):
    cfg, policy, tcfg = _setup("gaudp")
    res = train(
        policy,
        ListDataset(cfg),
        tcfg,
        tmp_path / "run",
        seed=1,
        device="cpu",
        task="LiftBarrier-rf",
        progress=False,
    )
    run = tmp_path / "run"
    assert res.step == 8 and res.checkpoint == run / "checkpoints" / "step_00000008"
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == list(range(1, 9)) and all("lr" in r and "loss" in r for r in lines)
    assert json.loads((run / "config.json").read_text())["task"] == "LiftBarrier-rf"
    assert not (run / "derived_inputs.pt").exists()  # the grid cache serves resumes; a finished run drops it
    meta = json.loads((res.checkpoint / "meta.json").read_text())
    for key in (
        "format_version",
        "package_versions",
        "config",
        "task",
        "num_arms",
        "image_size",
        "policy_kind",
    ):
        assert key in meta
    assert not any(k.startswith("reconstructor.") for k in load_file(res.checkpoint / "model.safetensors"))
    loaded, _ = load_policy(
        run, reconstructor=tiny_reconstructor(), task="LiftBarrier-rf", num_arms=2, kind="gaudp"
    )
    ema = load_file(res.checkpoint / "ema.safetensors")
    params = dict(loaded.named_parameters())
    assert all(torch.equal(params[k], v) for k, v in ema.items())
    batch = make_batch(cfg, 2)
    assert loaded.predict_chunk(batch, torch.Generator().manual_seed(0)).shape == (2, 6, 16)
    with pytest.raises(MismatchError, match="arm count"):
        load_policy(run, num_arms=3)
    with pytest.raises(MismatchError, match="task"):
        load_policy(run, task="StackCube-rf")
    with pytest.raises(MismatchError, match="policy kind"):
        load_policy(run, kind="dp")
    with pytest.raises(MismatchError, match="image size"):
        load_policy(run, image_size=(240, 320))
    (res.checkpoint / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CorruptArtifactError):
        load_policy(run)


def test_exact_resume(tmp_path):
    cfg, policy, tcfg = _setup("dp")
    data = ListDataset(cfg)
    full = train(policy, data, tcfg, tmp_path / "a", seed=3, device="cpu", progress=False)
    # interrupted copy: only the step-4 checkpoint survives, then resume to 8
    b = tmp_path / "b"
    shutil.copytree(tmp_path / "a", b)
    shutil.rmtree(b / "checkpoints" / "step_00000008")
    (b / "checkpoints" / "latest.json").write_text(json.dumps({"dir": "step_00000004", "step": 4}))
    _, fresh, _ = _setup("dp", seed=99)  # different init: everything must come from the checkpoint
    resumed = train(fresh, data, tcfg, b, seed=3, device="cpu", progress=False)
    assert resumed.step == 8
    wa = load_file(full.checkpoint / "model.safetensors")
    wb = load_file(resumed.checkpoint / "model.safetensors")
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    ea, eb = load_file(full.checkpoint / "ema.safetensors"), load_file(resumed.checkpoint / "ema.safetensors")
    assert all(torch.equal(ea[k], eb[k]) for k in ea)
    la = [json.loads(x)["loss"] for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    lb = [json.loads(x)["loss"] for x in (b / "metrics.jsonl").read_text().splitlines()]
    assert la == lb


def test_nan_loss_stops_and_keeps_last_good(tmp_path):
    run = tmp_path / "run"
    cfg, tcfg = _train_four_steps(run)
    bad = ListDataset(cfg)
    for item in bad.items:
        item[OBS_STATE] = torch.full_like(item[OBS_STATE], float("nan"))
    _, fresh, _ = _setup("dp")
    with pytest.raises(TrainingDivergedError, match="step 5.*step_00000004"):
        train(fresh, bad, tcfg, run, seed=0, device="cpu", progress=False)
    assert resolve_checkpoint(run).name == "step_00000004"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, out: str) -> None:
    import torch.distributed as dist

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        _train_four_steps(out)
    finally:
        dist.destroy_process_group()


@pytest.mark.slow
def test_ddp_two_process_gloo(tmp_path):
    import torch.multiprocessing as mp

    out = str(tmp_path / "ddp")
    mp.spawn(_ddp_worker, args=(2, _free_port(), out), nprocs=2, join=True)
    ckpt = resolve_checkpoint(out)
    assert ckpt is not None and ckpt.name == "step_00000004"
    meta = json.loads((ckpt / "meta.json").read_text())
    assert meta["world_size"] == 2 and meta["policy_kind"] == "dp"
    policy, _ = load_policy(out)  # same format as single-process runs
    assert policy.predict_chunk(make_batch(policy.cfg, 1), torch.Generator().manual_seed(0)).shape == (
        1,
        6,
        16,
    )


class SlidingDataset(torch.utils.data.Dataset):
    """Windows over one sequence, so consecutive items share frames (like WindowDataset)."""

    def __init__(self, cfg, frames=10, depth=False):
        seq = make_batch(cfg, frames, 0, depth=depth)
        self.seq = {k: v[:, 0] for k, v in seq.items() if k != "action"}  # frame f = sample f's first step
        self.actions = seq["action"][:, 0]
        self.cfg = cfg
        self.n = frames - cfg.n_obs_steps + 1

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        to = self.cfg.n_obs_steps
        item = {k: v[i : i + to] for k, v in self.seq.items()}
        item["action"] = self.actions[
            torch.clamp(torch.arange(i, i + self.cfg.horizon), max=len(self.actions) - 1)
        ]
        return item


@pytest.mark.parametrize("kind", ["gaudp", "dp3"])
def test_derived_input_cache_is_exact_and_per_frame(kind):
    from gaudp.policy.cache import DerivedInputCache
    from gaudp.policy.policy import GRIDS, POINTS

    cfg, policy, _ = _setup(kind)
    data = SlidingDataset(cfg, depth=kind == "dp3")
    cache = DerivedInputCache(data, policy, dtype=torch.float32)
    assert cache.num_frames == 10 < len(data) * cfg.n_obs_steps
    key = GRIDS if kind == "gaudp" else POINTS
    for i in (0, 3, len(data) - 1):
        item = {k: v[None] for k, v in data[i].items()}
        direct = policy.derived_inputs(item)[key][0]
        assert torch.allclose(cache[i][key], direct, atol=1e-5)
    assert "depth" not in cache[0]  # gaudp data has none; DP3 items drop it (only clouds are used)


def test_derived_input_cache_file_is_reused_and_rebuilt_when_stale(tmp_path):
    """A resumed run reads the grids back; a changed reconstructor or a torn file derives them again."""
    from gaudp.policy.cache import DerivedInputCache
    from gaudp.policy.policy import GRIDS

    cfg, policy, _ = _setup("gaudp")
    data = SlidingDataset(cfg)
    path = tmp_path / "derived_inputs.pt"
    first = DerivedInputCache(data, policy, dtype=torch.float32, cache_file=path)
    assert path.is_file()
    # the features are a private memory map of the .bin beside it, not process memory: the file is mapped,
    # and a write to the features stays in this process
    bin_file = tmp_path / "derived_inputs.bin"
    assert bin_file.stat().st_size == first.features.numel() * 4
    assert str(bin_file) in Path("/proc/self/maps").read_text()
    on_disk, row = bin_file.read_bytes(), first.features[0].clone()
    first.features[0].add_(1.0)
    assert bin_file.read_bytes() == on_disk
    first.features[0].copy_(row)

    calls = []
    derive = policy.derived_inputs
    policy.derived_inputs = lambda obs: calls.append(obs["rgb"].shape[0]) or derive(obs)
    again = DerivedInputCache(data, policy, dtype=torch.float32, cache_file=path)
    assert sum(calls) == 2 < first.num_frames  # only the check frames were derived
    assert torch.equal(again.features, first.features)
    first_features, num_frames = first.features.clone(), first.num_frames
    del first  # the loaded features alone: still a private map of the file
    assert str(bin_file) in Path("/proc/self/maps").read_text()
    again.features[-1].add_(1.0)
    assert bin_file.read_bytes() == on_disk

    policy.set_reconstructor(tiny_reconstructor(seed=1))  # another one: the stored grids no longer match it
    calls.clear()
    stale = DerivedInputCache(data, policy, dtype=torch.float32, cache_file=path)
    assert sum(calls) == 2 + num_frames
    direct = derive({k: v[None] for k, v in data[0].items()})[GRIDS][0]
    assert torch.allclose(stale[0][GRIDS], direct, atol=1e-5)
    assert not torch.allclose(stale.features, first_features, atol=1e-3)

    path.write_bytes(path.read_bytes()[:100])  # torn: rebuilt, not a crash
    calls.clear()
    torn = DerivedInputCache(data, policy, dtype=torch.float32, cache_file=path)
    assert sum(calls) == num_frames and torch.equal(torn.features, stale.features)
    bin_file = tmp_path / "derived_inputs.bin"
    bin_file.write_bytes(bin_file.read_bytes()[:-4])  # a .bin shorter than its description: rebuilt
    calls.clear()
    short = DerivedInputCache(data, policy, dtype=torch.float32, cache_file=path)
    assert sum(calls) == num_frames and torch.equal(short.features, stale.features)
    calls.clear()
    DerivedInputCache(data, policy, dtype=torch.float16, cache_file=path)  # another dtype: derived again
    assert sum(calls) == num_frames
    calls.clear()
    grown = SlidingDataset(cfg, frames=12)  # frames the file lacks: derived again
    assert DerivedInputCache(grown, policy, dtype=torch.float16, cache_file=path).num_frames == 12
    assert sum(calls) == 12


class _StopsTraining(torch.utils.data.Dataset):
    """A dataset whose `stop_at`-th read raises, as a kill would end the run (the cache reads come first)."""

    def __init__(self, inner, stop_at: int):
        self.inner, self.stop_at, self.reads = inner, stop_at, 0

    def __len__(self):
        return len(self.inner)

    def __getitem__(self, i):
        self.reads += 1
        if self.reads == self.stop_at:
            raise KeyboardInterrupt
        return self.inner[i]


def test_an_interrupted_gaudp_run_resumes_from_its_grid_file(tmp_path):
    cfg, policy, tcfg = _setup("gaudp")
    data, run = ListDataset(cfg), tmp_path / "run"
    # 16 windows are read to index and again to derive; then 4 per step: stop in step 6, after step 4's checkpoint
    with pytest.raises(KeyboardInterrupt):
        train(
            policy, _StopsTraining(data, 2 * 16 + 4 * 5 + 2), tcfg, run, seed=1, device="cpu", progress=False
        )
    assert resolve_checkpoint(run).name == "step_00000004" and (run / "derived_inputs.pt").is_file()
    calls = []
    derive = policy.derived_inputs
    policy.derived_inputs = lambda obs: calls.append(obs["rgb"].shape[0]) or derive(obs)
    res = train(policy, data, tcfg, run, seed=1, device="cpu", progress=False)
    assert res.step == 8 and sum(calls) == 2  # only the check frames were derived on resume
    assert not list(run.glob("*derived_inputs*"))  # finished: the .pt and the .bin are gone


def test_a_gaudp_run_refuses_to_resume_on_other_reconstructor_weights(tmp_path):
    from gaudp.policy.run import weights_digest
    from gaudp.policy.trainer import _write_run_config

    _, policy, _ = _setup("gaudp")
    run_config = {
        "policy": {},
        "task": "T",
        "seed": 0,
        "recon": {"weights_sha256": weights_digest(policy.reconstructor)},
    }
    _write_run_config(tmp_path, run_config, resume=False)
    _write_run_config(tmp_path, run_config, resume=True)  # the same weights resume
    with torch.no_grad():
        next(policy.reconstructor.parameters()).add_(1e-3)
    other = {**run_config, "recon": {"weights_sha256": weights_digest(policy.reconstructor)}}
    with pytest.raises(MismatchError, match="other reconstructor weights"):
        _write_run_config(tmp_path, other, resume=True)


def test_a_resume_refuses_another_optimisation_recipe_and_takes_a_longer_one(tmp_path):
    """Resuming under another batch size or learning rate would train neither recipe: refused, naming the
    field. Running longer or saving more often is what a resume is for. A run saved with the old spellings
    of the step fields resumes under the new ones."""
    from gaudp.policy.trainer import _RESUME_MAY_CHANGE, _write_run_config

    names = {f.name for f in dataclasses.fields(TrainConfig)}
    assert set(_RESUME_MAY_CHANGE) <= names  # a renamed field would otherwise be compared again
    cfg, policy, tcfg = _setup("dp")
    data, run = ListDataset(cfg), tmp_path / "run"

    def resume(**change):
        return train(
            policy, data, dataclasses.replace(tcfg, **change), run, seed=0, device="cpu", progress=False
        )

    resume(max_steps=4)
    assert resume(max_steps=8, ckpt_every=2).step == 8
    with pytest.raises(MismatchError, match=r"train\.lr"):
        resume(max_steps=12, lr=tcfg.lr * 10)
    with pytest.raises(MismatchError, match=r"train\.batch_size"):
        resume(max_steps=12, batch_size=2)
    saved = json.loads((run / "config.json").read_text())
    old = {k: v for k, v in saved["train"].items() if k not in ("steps", "ckpt_every")}
    old |= {"max_steps": 8, "checkpoint_every": 2}
    (run / "config.json").write_text(json.dumps({**saved, "train": old}))
    _write_run_config(run, saved, resume=True)  # the old spellings are the same run
