"""Bad input, table-driven: every command with bad flags, missing files, wrong types, out-of-range numbers and
mismatched artefacts exits non-zero with ONE error line that names the input (or click's usage error), and
never a traceback. Runs the real entry point (workbench.cli.main) in-process against tiny real artefacts."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests.helpers.policy import tiny_dp
from tests.helpers.records import tiny_record
from tests.helpers.store import synthetic_store
from tests.helpers.tally import tally

CASES: list[tuple[str, list[str], str]] = []  # (id, argv with {placeholders}, substring the error must name)


def case(cid: str, argv: str, names: str) -> None:
    CASES.append((cid, argv.split(), names))


# tasks / version
case("tasks-bad-flag", "tasks --bogus", "--bogus")
case("version-bad-flag", "version --x", "--x")
# render
case("render-unknown-task", "render --task NoSuchTask-rf --out {tmp}/r", "NoSuchTask-rf")
case("render-seed-not-int", "render --task LiftBarrier-rf --seed abc", "--seed")
case("render-negative-seed", "render --task LiftBarrier-rf --seed -1 --out {tmp}/r", "--seed")
case("render-seed-too-large", "render --task LiftBarrier-rf --seed 99999999999 --out {tmp}/r", "--seed")
case("render-bad-profile", "render --task LiftBarrier-rf --profile ugly --out {tmp}/r", "ugly")
case("render-out-is-file", "render --task LiftBarrier-rf --out {garbage}", "garbage")
# collect
case("collect-negative-episodes", "collect --task LiftBarrier-rf --episodes -3 --out {tmp}/c", "--episodes")
case("collect-episodes-not-int", "collect --task LiftBarrier-rf --episodes two --out {tmp}/c", "--episodes")
case(
    "collect-zero-workers",
    "collect --task LiftBarrier-rf --episodes 2 --workers 0 --out {tmp}/c",
    "--workers",
)
case(
    "collect-negative-seed",
    "collect --task LiftBarrier-rf --episodes 2 --seed-start -1 --out {tmp}/c",
    "--seed-start",
)
case(
    "collect-seed-too-large",
    "collect --task LiftBarrier-rf --episodes 2 --seed-start 4294967290 --out {tmp}/c",
    "--seed-start",
)
case("collect-out-is-file", "collect --task LiftBarrier-rf --episodes 2 --out {garbage}", "--out")
case("collect-store-other-task", "collect --task ThreeRobotsStackCube-rf --episodes 2 --out {store}", "task")
case(
    "collect-store-other-profile",
    "collect --task LiftBarrier-rf --episodes 2 --profile paper --out {store}",
    "profile",
)
case("collect-missing-out", "collect --task LiftBarrier-rf --episodes 2", "--out")
# dataset info
case("dataset-info-missing", "dataset info {tmp}/nowhere", "nowhere")
case("dataset-info-corrupt", "dataset info {corrupt_store}", "corrupt_store")
case("dataset-info-no-arg", "dataset info", "PATH")
# train
case(
    "train-unknown-policy",
    "train --policy xyz --task LiftBarrier-rf --data {store} --preset tiny --out {tmp}/t",
    "xyz",
)
case(
    "train-store-other-task",
    "train --policy dp --task TwoRobotsStackCube-rf --data {store} --preset tiny --out {tmp}/t",
    "TwoRobotsStackCube-rf",
)
case(
    "train-missing-store",
    "train --policy dp --task LiftBarrier-rf --data {tmp}/none --preset tiny --out {tmp}/t",
    "none",
)
case(
    "train-bad-preset",
    "train --policy dp --task LiftBarrier-rf --data {store} --preset huge --out {tmp}/t",
    "huge",
)
case(
    "train-negative-steps",
    "train --policy dp --task LiftBarrier-rf --data {store} --preset tiny --steps -1 --out {tmp}/t",
    "--steps",
)
case(
    "train-zero-batch",
    "train --policy dp --task LiftBarrier-rf --data {store} --preset tiny --batch-size 0 --out {tmp}/t",
    "--batch-size",
)
case(
    "train-bad-device",
    "train --policy dp --task LiftBarrier-rf --data {store} --preset tiny --device tpu --out {tmp}/t",
    "--device",
)
case("train-steps-not-int", "train --policy dp --task LiftBarrier-rf --data {store} --steps 1.5", "--steps")
case(
    "train-resume-other-kind",
    "train --policy dp3 --task LiftBarrier-rf --data {store} --preset tiny --out {policy_run}",
    "policy",
)
case(
    "train-recon-is-policy-ckpt",
    "train --policy gaudp --task LiftBarrier-rf --data {store} --preset tiny "
    "--recon {policy_ckpt} --out {tmp}/g",
    "reconstructor",
)
# train-recon / compare
case(
    "recon-finetune-zero-steps",
    "train-recon finetune --init {recon} --data {store} --preset tiny --steps 0 --out {tmp}/f",
    "--steps",
)
case(
    "recon-finetune-val-ratio",
    "train-recon finetune --init {recon} --data {store} --preset tiny --val-ratio 1.5 --out {tmp}/f",
    "--val-ratio",
)
case(
    "recon-finetune-init-is-policy",
    "train-recon finetune --init {policy_ckpt} --data {store} --preset tiny --out {tmp}/f",
    "reconstructor",
)
case(
    "recon-finetune-init-missing",
    "train-recon finetune --init {tmp}/no.ckpt --data {store} --preset tiny --out {tmp}/f",
    "no.ckpt",
)
case(
    "recon-finetune-zero-threads",
    "train-recon finetune --init {recon} --data {store} --preset tiny --threads 0 --out {tmp}/f",
    "--threads",
)
case(
    "recon-finetune-bad-preset",
    "train-recon finetune --init {recon} --data {store} --preset huge --out {tmp}/f",
    "huge",
)
case(
    "recon-finetune-negative-ssim",
    "train-recon finetune --init {recon} --data {store} --preset tiny --ssim-weight -1 --out {tmp}/f",
    "--ssim-weight",
)
case(
    "recon-finetune-aniso-ratio-below-one",
    "train-recon finetune --init {recon} --data {store} --preset tiny --aniso-ratio 0.5 --out {tmp}/f",
    "--aniso-ratio",
)
case(
    "recon-slim-wider-heads",
    "train-recon slim --init {recon} --data {store} --preset tiny --head-channels 64 --out {tmp}/s",
    "--head-channels",
)
case(
    "recon-slim-zero-heads",
    "train-recon slim --init {recon} --data {store} --preset tiny --head-channels 0 --out {tmp}/s",
    "--head-channels",
)
case(
    "recon-slim-init-is-policy",
    "train-recon slim --init {policy_ckpt} --data {store} --preset tiny --out {tmp}/s",
    "reconstructor",
)
case("recon-curves-missing-run", "train-recon curves --run {tmp}/norun", "norun")
case(
    "compare-a-is-policy",
    "compare --a {policy_ckpt} --b {recon} --data {store} --out {tmp}/cmp",
    "reconstructor",
)
case(
    "compare-missing-store", "compare --a {recon} --b {recon} --data {tmp}/nostore --out {tmp}/cmp", "nostore"
)
# eval / results
case(
    "eval-zero-episodes", "eval --task LiftBarrier-rf --source hold --episodes 0 --out {tmp}/e", "--episodes"
)
case("eval-unknown-task", "eval --task NoSuchTask-rf --source hold --out {tmp}/e", "NoSuchTask-rf")
case("eval-ckpt-other-task", "eval --task TwoRobotsStackCube-rf --ckpt {policy_run} --out {tmp}/e", "task")
case(
    "eval-ckpt-other-arm-count",
    "eval --task ThreeRobotsStackCube-rf --ckpt {policy_run} --out {tmp}/e",
    "task",
)
case("eval-ckpt-is-recon", "eval --task LiftBarrier-rf --ckpt {recon} --out {tmp}/e", "--ckpt")
case(
    "eval-bad-record-mode", "eval --task LiftBarrier-rf --source hold --record some --out {tmp}/e", "--record"
)
case("eval-bad-robustness", "eval --task LiftBarrier-rf --source hold --robustness fog --out {tmp}/e", "fog")
case(
    "eval-bad-device", "eval --task LiftBarrier-rf --ckpt {policy_run} --device tpu --out {tmp}/e", "--device"
)
case("eval-bad-source", "eval --task LiftBarrier-rf --source magic --out {tmp}/e", "--source")
case(
    "eval-bad-recon-dtype",
    "eval --task LiftBarrier-rf --source hold --recon-dtype fp8 --out {tmp}/e",
    "--recon-dtype",
)
case("eval-policy-no-ckpt", "eval --task LiftBarrier-rf --out {tmp}/e", "--ckpt")
case("results-missing-dir", "results {tmp}/noresults", "noresults")
case("results-not-a-dir", "results {garbage}", "garbage")
# serve / record
case("serve-missing-record", "serve --record {tmp}/none.npz --port 0", "none.npz")
case("serve-record-not-npz", "serve --record {store} --port 0", "--record")
case("serve-corrupt-record", "serve --record {garbage_npz} --port 0 --max-seconds 1", "garbage.npz")
case("serve-port-range", "serve --task LiftBarrier-rf --port 99999", "--port")
case("serve-ckpt-without-task", "serve --ckpt {policy_run} --port 0", "--task")
case("serve-bad-device", "serve --task LiftBarrier-rf --device tpu --port 0", "--device")
case("record-nothing", "record", "--store")
case("record-episode-range", "record --store {store} --episode 7 --out {tmp}/x.rrd", "--episode")
case("record-out-not-rrd", "record --record {rec} --out {tmp}/x.txt", "--out")
case("record-corrupt-npz", "record --record {garbage_npz} --out {tmp}/x.rrd", "garbage.npz")
case("record-corrupt-store", "record --store {corrupt_store} --out {tmp}/x.rrd", "corrupt_store")
case("record-episode-not-int", "record --store {store} --episode first", "--episode")


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory) -> dict[str, str]:
    import torch

    from gaudp.config import preset
    from gaudp.recon.checkpoint import save_checkpoint
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel
    from workbench.app.record_io import save_record

    root = tmp_path_factory.mktemp("cli")
    store = synthetic_store(root / "store").path
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        res = tiny_dp(store, root / "dp_run")
    finally:
        torch.set_num_threads(n)
    recon = save_checkpoint(root / "recon.ckpt", ReconModel(preset(ReconConfig, "tiny")))
    corrupt = root / "corrupt_store"
    synthetic_store(corrupt, episodes=1)
    (corrupt / "store.json").write_text("{ not json")
    (root / "garbage").write_bytes(b"not a directory")
    (root / "garbage.npz").write_bytes(b"PK\x03\x04 truncated zip")
    return {
        "tmp": str(root / "scratch"),
        "store": str(store),
        "policy_run": str(res.run_dir),
        "policy_ckpt": str(res.checkpoint),
        "recon": str(recon),
        "corrupt_store": str(corrupt),
        "garbage": str(root / "garbage"),
        "garbage_npz": str(root / "garbage.npz"),
        "rec": str(save_record(tiny_record(), root / "rec.npz")),
    }


def _invoke(argv: list[str], capsys) -> tuple[int | None, str, BaseException | None]:
    from workbench.cli import main

    old = sys.argv
    sys.argv = ["gaudp-workbench", *argv]
    code, exc = None, None
    try:
        main()
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except BaseException as e:  # noqa: BLE001 - an escaped exception is the defect we look for
        exc = e
    finally:
        sys.argv = old
    cap = capsys.readouterr()
    return code, cap.out + cap.err, exc


def _verdict(code, output: str, exc, names: str) -> str | None:
    """None when the case behaves; else what is wrong."""
    if exc is not None:
        return f"escaped {type(exc).__name__}: {str(exc)[:200]}"
    if code == 0:
        return "exit code 0"
    if "Traceback" in output:
        return "traceback in output"
    lines = [ln for ln in output.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    usage = "Usage:" in output and ("Error" in output or "error" in output)
    if errors:
        if len(errors) != 1 or lines[-1] != errors[0]:
            return f"error is not one final line: {lines[-3:]}"
        if names.lower() not in errors[0].lower():
            return f"error does not name {names!r}: {errors[0]}"
        return None
    if usage:
        return None if names.lower() in output.lower() else f"usage error does not name {names!r}"
    return f"no error line (exit {code}): {lines[-3:]}"


def test_every_command_rejects_bad_input_with_one_line(artefacts, capsys, monkeypatch) -> None:
    import torch

    monkeypatch.chdir(Path(artefacts["tmp"]).parent)
    monkeypatch.setenv("COLUMNS", "200")
    torch.set_num_threads(1)
    bad: dict[str, str] = {}
    for cid, argv, names in CASES:
        args = [a.format(**artefacts) for a in argv]
        code, out, exc = _invoke(args, capsys)
        why = _verdict(code, out, exc, names.format(**artefacts))
        if why is not None:
            bad[cid] = why
    commands = sorted({c[1][0] for c in CASES})
    tally("bad_input", "cli", len(CASES), len(CASES) - len(bad), [c[0] for c in CASES])
    assert not bad, "\n".join(f"{k}: {v}" for k, v in bad.items()) + f"\n(commands covered: {commands})"
