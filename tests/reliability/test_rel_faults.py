"""Faults: a write that fails part-way (disk full, injected at the k-th os.replace / os.fsync / file write) leaves
the previous store, checkpoint and record intact and raises; corrupt or truncated artefacts are one-line
GaudpErrors; a NaN loss stops training naming the step while the last good checkpoint stays loadable.

Counts go to test-artifacts/reliability.json (section faults)."""

from __future__ import annotations

import errno
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gaudp.errors import GaudpError
from tests.helpers.cli import train_args
from tests.helpers.policy import tiny_dp
from tests.helpers.records import tiny_record
from tests.helpers.store import spec_episode, synthetic_store
from tests.helpers.tally import tally

PROBES = (1, 2, 3, 5, 8, 13, 21, 34, 55, 89, 144, 233, 377)  # k-th call that fails, until a write completes


class DiskFull:
    """Make the k-th call of module.name raise ENOSPC; `partial` first writes half the payload (a real short write)."""

    def __init__(self, monkeypatch, module, name: str, k: int, partial=None):
        self.k, self.calls, self.fired = k, 0, False
        orig = getattr(module, name)

        def wrapper(*a, **kw):
            if name == "fsync" and _is_dir_fd(a[0]):
                return orig(*a, **kw)  # directory fsync is best effort by design (gaudp.io._fsync_dir)
            self.calls += 1
            if self.calls == self.k:
                self.fired = True
                if partial is not None:
                    partial(*a, **kw)
                raise OSError(errno.ENOSPC, "No space left on device (injected)")
            return orig(*a, **kw)

        monkeypatch.setattr(module, name, wrapper)


def _is_dir_fd(fd) -> bool:
    import stat

    try:
        return stat.S_ISDIR(os.fstat(fd).st_mode)
    except (OSError, TypeError):
        return False


def _tree(path: Path) -> dict[str, bytes]:
    skip = (".lock", ".writer.lock")
    return {
        str(p.relative_to(path)): p.read_bytes()
        for p in sorted(path.rglob("*"))
        if p.is_file() and not p.name.endswith(skip) and "tmp" not in p.relative_to(path).parts
    }


def _half_zarr_put(path, value, exclusive=False):
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    b = bytes(value.as_buffer_like())
    Path(path).write_bytes(b[: len(b) // 2])


# -------------------------------------------------------------------------------------------- disk full
@pytest.mark.slow
def test_disk_full_mid_store_write_leaves_previous_store(tmp_path: Path, monkeypatch) -> None:
    import zarr.storage._local as zlocal

    from gaudp.data import EpisodeStore

    store = synthetic_store(tmp_path / "s", T=4, h=16, w=20, episodes=1)
    tried = passed = 0
    problems = []
    targets = [
        ("os.replace", os, "replace", None),
        ("os.fsync", os, "fsync", None),
        ("zarr chunk write (half written)", zlocal, "_put", _half_zarr_put),
    ]
    for label, mod, name, partial in targets:
        for k in PROBES:
            before = _tree(store.path)
            with monkeypatch.context() as m:
                inj = DiskFull(m, mod, name, k, partial)
                try:
                    ok = EpisodeStore.open(store.path).write_episode(spec_episode(store.spec, 100 + tried))
                    err = None
                except OSError as e:
                    ok, err = False, e
            if not inj.fired:  # fewer than k calls: the write completed; undo it and go to the next target
                assert ok
                break
            tried += 1
            try:
                assert err is not None and err.errno == errno.ENOSPC, (
                    f"{label} k={k}: failure not reported ({err})"
                )
                after = EpisodeStore.open(store.path)
                after.verify()
                assert len(after) == 1, f"{label} k={k}: {len(after)} episodes listed"
                assert _tree(store.path).get("store.json") == before["store.json"]
                after.clean()
                assert _tree(store.path) == before, f"{label} k={k}: files changed"
                passed += 1
            except AssertionError as e:
                problems.append(str(e))
        # reset for the next target: back to one episode
        s = EpisodeStore.open(store.path)
        if len(s) > 1:
            m = json.loads((store.path / "store.json").read_text())
            m["episodes"] = m["episodes"][:1]
            (store.path / "store.json").write_text(json.dumps(m))
            EpisodeStore.open(store.path).clean()
    assert EpisodeStore.open(store.path).write_episode(
        spec_episode(store.spec, 999)
    )  # the disk "has space" again
    tally("faults", "disk_full_store_write", tried, passed)
    assert tried >= 10 and passed == tried, problems


def _tiny_run(root: Path, steps: int):
    store = root / "store"
    if not store.exists():
        synthetic_store(store)
    return tiny_dp(store, root / "run", steps, seed=1)


def _half_save_file(tensors, filename, metadata=None):
    Path(filename).write_bytes(b"\x00" * 64)


def _half_torch_save(obj, f, *a, **kw):
    Path(f).write_bytes(b"PK\x03\x04partial")


@pytest.mark.slow
def test_disk_full_mid_checkpoint_keeps_last_good(tmp_path: Path, monkeypatch) -> None:
    import gaudp.policy.checkpoint as pc
    from gaudp.policy.checkpoint import load_policy, resolve_checkpoint

    torch.set_num_threads(1)
    _tiny_run(tmp_path, 4)
    good = resolve_checkpoint(tmp_path / "run")
    assert good.name == "step_00000004"
    ref = {k: v.clone() for k, v in load_policy(tmp_path / "run")[0].state_dict().items()}
    tried = passed = 0
    problems = []
    targets = [
        ("safetensors write (short)", pc, "save_file", _half_save_file, (1, 2)),
        ("torch.save train state (short)", torch, "save", _half_torch_save, (1,)),
        ("os.replace", os, "replace", None, (1, 2, 3, 4, 5, 6)),
        ("os.fsync", os, "fsync", None, (1, 3, 5, 8)),
    ]
    for label, mod, name, partial, ks in targets:
        for k in ks:
            with monkeypatch.context() as m:
                inj = DiskFull(m, mod, name, k, partial)
                try:
                    _tiny_run(tmp_path, 8)
                    err = None
                except OSError as e:
                    err = e
            if not inj.fired:
                break
            tried += 1
            try:
                assert err is not None and err.errno == errno.ENOSPC, f"{label} k={k}: not reported ({err})"
                ck = resolve_checkpoint(tmp_path / "run")
                assert ck.name == "step_00000004", f"{label} k={k}: latest is now {ck.name}"
                pol, _ = load_policy(tmp_path / "run")
                assert all(torch.equal(ref[n], t) for n, t in pol.state_dict().items()), (
                    f"{label} k={k}: changed"
                )
                passed += 1
            except (AssertionError, GaudpError) as e:
                problems.append(f"{label} k={k}: {e}")
    tally("faults", "disk_full_policy_checkpoint", tried, passed)
    assert tried >= 6 and passed == tried, problems
    assert _tiny_run(tmp_path, 8).step == 8  # and the run still finishes afterwards


def _fail_first_call(monkeypatch, targets, write, check, what: str, problems: list[str]) -> tuple[int, int]:
    """For each (label, module, name, partial) target, fail its first call during write() (which must raise
    OSError), then check() that the previous artefact survived; returns (tried, passed), problems collected."""
    tried = passed = 0
    for label, mod, name, partial in targets:
        with monkeypatch.context() as m:
            DiskFull(m, mod, name, 1, partial)
            tried += 1
            try:
                with pytest.raises(OSError):
                    write()
                check()
                passed += 1
            except AssertionError as e:
                problems.append(f"{what} {label}: {e}")
    return tried, passed


def test_disk_full_mid_record_and_recon_checkpoint_keep_previous(tmp_path: Path, monkeypatch) -> None:
    import gaudp.recon.checkpoint as rc
    from gaudp.config import preset
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel
    from workbench.app.record_io import load_record, save_record

    problems = []
    # records: np.savez writes into the temp file, then the rename; fail at both
    path = save_record(tiny_record(), tmp_path / "r.npz")
    before = path.read_bytes()
    newer = tiny_record(T=5)

    def half_savez(f, **arrays):
        f.write(b"PK\x03\x04 half an archive")

    def record_kept() -> None:
        assert path.read_bytes() == before and load_record(path).num_steps == 3
        assert [p.name for p in tmp_path.iterdir()] == ["r.npz"], "temp file left behind"

    rec_tried, rec_passed = _fail_first_call(
        monkeypatch,
        (
            ("np.savez (short)", np, "savez", half_savez),
            ("os.replace", os, "replace", None),
            ("os.fsync", os, "fsync", None),
        ),
        lambda: save_record(newer, path),
        record_kept,
        "record",
        problems,
    )
    # reconstructor checkpoint written over an existing one: fail while writing the weights / train state
    model = ReconModel(preset(ReconConfig, "tiny"))
    ck = rc.save_checkpoint(tmp_path / "m.ckpt", model, state={"step": 1})
    w0 = (ck / "model.safetensors").read_bytes()

    def checkpoint_kept() -> None:
        assert (ck / "model.safetensors").read_bytes() == w0
        assert rc.load_checkpoint(ck, with_state=True).state["step"] == 1

    ck_tried, ck_passed = _fail_first_call(
        monkeypatch,
        (
            ("safetensors write (short)", rc, "save_file", _half_save_file),
            ("torch.save state (short)", torch, "save", _half_torch_save),
        ),
        lambda: rc.save_checkpoint(tmp_path / "m.ckpt", model, state={"step": 2}),
        checkpoint_kept,
        "recon",
        problems,
    )
    tried, passed = rec_tried + ck_tried, rec_passed + ck_passed
    tally("faults", "disk_full_record_and_recon_checkpoint", tried, passed)
    assert passed == tried, problems


# ------------------------------------------------------------------------------------- corrupt artefacts
def _one_line(fn) -> str | None:
    """None if fn raises a one-line GaudpError; else what happened."""
    try:
        fn()
    except GaudpError as e:
        return None if "\n" not in str(e) and str(e) else f"multi-line or empty message: {e!r}"
    except Exception as e:  # noqa: BLE001
        return f"escaped {type(e).__name__}: {str(e)[:160]}"
    return "no error raised"


def _truncate(p: Path, frac: float = 0.5) -> None:
    b = p.read_bytes()
    p.write_bytes(b[: int(len(b) * frac)])


def _flip(p: Path, at: float = 0.6) -> None:
    b = bytearray(p.read_bytes())
    b[int(len(b) * at)] ^= 0xFF
    p.write_bytes(bytes(b))


def test_corrupt_and_truncated_artefacts_are_one_line_errors(tmp_path: Path) -> None:
    import shutil

    from gaudp.data import EpisodeStore
    from gaudp.policy.checkpoint import load_policy
    from gaudp.recon.checkpoint import load_checkpoint, save_checkpoint
    from workbench.app.record_io import load_record, save_record

    torch.set_num_threads(1)
    res = _tiny_run(tmp_path, 4)
    run, good_ck = res.run_dir, res.checkpoint
    cases: dict[str, str | None] = {}

    def policy_case(name: str, damage, load=lambda r: load_policy(r)):
        r = tmp_path / f"p_{name}"
        shutil.copytree(run, r)
        damage(r / "checkpoints" / good_ck.name, r)
        cases[f"policy: {name}"] = _one_line(lambda: load(r))

    policy_case("truncated model.safetensors", lambda c, r: _truncate(c / "model.safetensors"))
    policy_case("truncated ema.safetensors", lambda c, r: _truncate(c / "ema.safetensors", 0.3))
    policy_case("garbage meta.json", lambda c, r: (c / "meta.json").write_text("{ nope"))
    policy_case("latest.json garbage", lambda c, r: (r / "checkpoints" / "latest.json").write_text("[]"))
    policy_case(
        "latest.json names a missing dir",
        lambda c, r: (r / "checkpoints" / "latest.json").write_text('{"dir": "step_00000099", "step": 99}'),
    )

    def resume(r):
        tiny_dp(tmp_path / "store", r, 8, seed=1)

    policy_case("truncated train_state.pt on resume", lambda c, r: _truncate(c / "train_state.pt"), resume)

    recon = save_checkpoint(
        tmp_path / "r.ckpt",
        __import__("gaudp.recon.model", fromlist=["ReconModel"]).ReconModel(
            __import__("gaudp.config", fromlist=["preset"]).preset(
                __import__("gaudp.recon.config", fromlist=["ReconConfig"]).ReconConfig, "tiny"
            )
        ),
    )
    for name, damage in (
        ("truncated model.safetensors", lambda c: _truncate(c / "model.safetensors")),
        ("garbage config.json", lambda c: (c / "config.json").write_text("{")),
        ("missing weights", lambda c: (c / "model.safetensors").unlink()),
    ):
        c = tmp_path / f"r_{name.replace(' ', '_')}.ckpt"
        shutil.copytree(recon, c)
        damage(c)
        cases[f"recon: {name}"] = _one_line(lambda c=c: load_checkpoint(c))

    synthetic_store(tmp_path / "store_ref", T=6, h=16, w=20, episodes=1)
    chunks = sorted(
        p for p in (tmp_path / "store_ref" / "episodes").rglob("*") if p.is_file() and "c" in p.parts
    )
    rgb_chunk = next(p for p in chunks if "rgb" in p.parts)
    for name, damage in (
        ("flipped byte in an rgb chunk", lambda s: _flip(s / rgb_chunk.relative_to(tmp_path / "store_ref"))),
        ("truncated rgb chunk", lambda s: _truncate(s / rgb_chunk.relative_to(tmp_path / "store_ref"))),
        ("deleted rgb chunk", lambda s: (s / rgb_chunk.relative_to(tmp_path / "store_ref")).unlink()),
        ("truncated manifest", lambda s: _truncate(s / "store.json")),
        ("episode dir missing", lambda s: shutil.rmtree(next((s / "episodes").iterdir()))),
    ):
        s = tmp_path / f"s_{name.replace(' ', '_')}"
        shutil.copytree(tmp_path / "store_ref", s)
        damage(s)
        cases[f"store: {name}"] = _one_line(lambda s=s: EpisodeStore.open(s).verify())

    rec = save_record(tiny_record(), tmp_path / "rec.npz")
    for frac in (0.0, 0.1, 0.5, 0.9, 0.999):
        p = tmp_path / f"rec_t{frac}.npz"
        p.write_bytes(rec.read_bytes()[: int(rec.stat().st_size * frac)])
        cases[f"record: truncated to {frac:.1%}"] = _one_line(lambda p=p: load_record(p))
    for at in (0.3, 0.6):
        p = tmp_path / f"rec_f{at}.npz"
        shutil.copy(rec, p)
        _flip(p, at)
        cases[f"record: flipped byte at {at:.0%}"] = _one_line(lambda p=p: load_record(p))

    bad = {k: v for k, v in cases.items() if v is not None}
    tally("faults", "corrupt_or_truncated_artefacts", len(cases), len(cases) - len(bad), sorted(cases))
    assert not bad, bad


def test_nan_loss_stops_cli_training_naming_step_and_keeps_checkpoint(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    from gaudp.data import EpisodeStore
    from gaudp.policy.checkpoint import load_policy, resolve_checkpoint
    from workbench.cli import main

    torch.set_num_threads(1)
    _tiny_run(tmp_path, 4)
    poisoned = tmp_path / "nan_store"
    src = EpisodeStore.open(tmp_path / "store")
    dst = EpisodeStore.create_or_open(poisoned, src.spec)
    for i in range(len(src)):
        ep = src.read_episode(i)
        ep.action[2:] = np.nan
        dst.write_episode(ep)
    argv = ["gaudp-workbench", *train_args("dp", poisoned, tmp_path / "run", "--seed", "1", steps=8)]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as ex:
        main()
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    ok = (
        ex.value.code == 2
        and err
        and err[-1].startswith("error:")
        and "step 5" in err[-1]
        and "step_00000004" in err[-1]
        and resolve_checkpoint(tmp_path / "run").name == "step_00000004"
    )
    load_policy(tmp_path / "run")
    tally("faults", "nan_loss_stops_training", 1, int(bool(ok)))
    assert ok, (ex.value.code, err[-3:])
