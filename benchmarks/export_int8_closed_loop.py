"""What storing a policy as int8 (export --dtype int8) changes in closed loop: the policy as stored and its int8
copy evaluated on the same seeds with the same protocol, episode by episode.

`export_int8.py --part policy` measures the open-loop action change on held-out windows; this measures what a
table cell reads: successes, and how many episodes change outcome. The baseline, measured in the same run, is
the stored policy itself; with --reference (a committed episodes.jsonl of the same cell and protocol) the
stored policy's rerun is compared with it too, the change a rerun alone makes (threading and timing let two
runs of one policy part ways in a few episodes). Both evaluations resume in --workdir, episode by episode.

    .venv/bin/python benchmarks/export_int8_closed_loop.py --policy checkpoints/gaudp_LiftBarrier-rf_cpu \\
        --task LiftBarrier-rf --train-data STORE --workdir DIR [--episodes 100] [--seed-start 1000] \\
        [--inference-steps 10] [--step-cap 4] [--reference results/cpu-main/LiftBarrier-rf/gaudp/episodes.jsonl] \\
        [--out results/efficiency/export_int8_closed_loop_LiftBarrier-rf.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._report import repo_path, write_report  # noqa: E402
from gaudp.evaluate.episode_log import read_episodes  # noqa: E402
from gaudp.evaluate.eval import EvalConfig, evaluate  # noqa: E402
from gaudp.evaluate.stats import wilson_interval  # noqa: E402
from gaudp.export import export_policy, stored_dtype  # noqa: E402
from gaudp.policy.checkpoint import read_meta, recorded_recon_path, resolve_checkpoint  # noqa: E402


def _episodes(path: Path) -> dict[int, dict]:
    return {int(r["seed"]): r for r in read_episodes(path)[0]}


def _paired(a: dict[int, dict], b: dict[int, dict]) -> dict:
    """Episode-by-episode agreement of two evaluations over the seeds both hold."""
    seeds = sorted(a.keys() & b.keys())
    flips = [s for s in seeds if bool(a[s]["success"]) != bool(b[s]["success"])]
    return {
        "episodes": len(seeds),
        "outcome_changes": len(flips),
        "failure_to_success": sum(bool(b[s]["success"]) for s in flips),
        "success_to_failure": sum(bool(a[s]["success"]) for s in flips),
        "same_length": sum(a[s]["steps"] == b[s]["steps"] for s in seeds),
        "changed_seeds": flips,
    }


def _summary(eps: dict[int, dict]) -> dict:
    k, n = sum(bool(r["success"]) for r in eps.values()), len(eps)
    lo, hi = wilson_interval(k, n)
    return {"successes": k, "episodes": n, "wilson95": [round(lo, 4), round(hi, 4)]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True, help="a policy checkpoint or export, as stored now")
    ap.add_argument("--task", required=True)
    ap.add_argument("--train-data", default=None, help="its training store (needed for --step-cap)")
    ap.add_argument("--workdir", required=True, help="where the int8 copy and both evaluations are written")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed-start", type=int, default=1000)
    ap.add_argument("--inference-steps", type=int, default=10)
    ap.add_argument("--step-cap", type=float, default=4.0)
    ap.add_argument("--reference", default=None, help="a committed episodes.jsonl of the same cell")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)

    ckpt = resolve_checkpoint(args.policy)
    if ckpt is None:
        raise SystemExit(f"--policy {args.policy}: no policy checkpoint there")
    meta = read_meta(ckpt)
    stored_as = stored_dtype(meta)
    if stored_as == "int8":
        raise SystemExit(f"--policy {args.policy}: stored as int8 already; nothing to compare")
    if args.reference and not Path(args.reference).is_file():
        raise SystemExit(f"--reference {args.reference}: no such file")
    work = Path(args.workdir)
    recon = recorded_recon_path(meta, ckpt)
    int8_dir = work / "policy_int8"
    if (int8_dir / "model.safetensors").exists():  # a rerun resumes: the copy must be this policy's
        made_from = (read_meta(int8_dir).get("exported") or {}).get("from")
        if made_from != str(ckpt.resolve()):
            raise SystemExit(f"--workdir {work}: its int8 copy was made from {made_from}, not {ckpt}")
    else:
        export_policy(ckpt, int8_dir, dtype="int8", recon=recon)
    cfg = EvalConfig(
        task=args.task,
        episodes=args.episodes,
        seed_start=args.seed_start,
        record="none",
        inference_steps=args.inference_steps,
        step_cap=args.step_cap,
    )
    runs = {}
    for name, policy in ((stored_as, ckpt), ("int8", int8_dir)):
        evaluate(cfg, work / f"eval_{name}", ckpt=policy, recon=recon, train_data=args.train_data)
        runs[name] = _episodes(work / f"eval_{name}" / "episodes.jsonl")
    run = {
        "policy": repo_path(args.policy),
        "task": args.task,
        "protocol": {
            "episodes": args.episodes,
            "seed_start": args.seed_start,
            "inference_steps": args.inference_steps,
            "step_cap": args.step_cap,
        },
        "policy_mb": {
            stored_as: (ckpt / "model.safetensors").stat().st_size / 1e6,
            "int8": (int8_dir / "model.safetensors").stat().st_size / 1e6,
        },
        stored_as: _summary(runs[stored_as]),
        "int8": _summary(runs["int8"]),
        f"{stored_as}_vs_int8": _paired(runs[stored_as], runs["int8"]),
    }
    if args.reference:
        ref = _episodes(Path(args.reference))
        run["reference"] = {"path": repo_path(args.reference), **_summary(ref)}
        run[f"reference_vs_{stored_as}_rerun"] = _paired(ref, runs[stored_as])
    for key in [k for k in run if k.endswith(("_vs_int8", "_rerun"))]:
        p = run[key]
        print(
            f"{key}: {p['outcome_changes']} of {p['episodes']} episodes change outcome "
            f"({p['failure_to_success']} to success, {p['success_to_failure']} to failure), "
            f"{p['same_length']} run the same number of steps"
        )
    for name in (stored_as, "int8"):
        s = run[name]
        print(
            f"{name}: {s['successes']}/{s['episodes']} [{100 * s['wilson95'][0]:.1f}, {100 * s['wilson95'][1]:.1f}]"
        )
    write_report(args.out, run)


if __name__ == "__main__":
    main()
