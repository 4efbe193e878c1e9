"""What storing a GauDP policy's reconstructor, or the policy itself, as int8 (export --dtype int8) changes,
against how it is stored now.

For held-out windows of an episode store: with --part recon (the default), the dispatched Gaussian grids each
reconstructor gives (means in millimetres, the store's depth quantum; opacity; colour), and the policy's
action chunk from each with the same starting noise; with --part policy, the action chunk of the stored
policy and of its int8 copy, both reading the same reconstructor, from the same noise. The baseline,
measured in the same run: the policy and reconstructor as stored sampled from two different noises, the
spread a rollout already has from one call to the next. Goal: the int8 action change is a small fraction
(< 0.1x) of that spread. With --other-recon, the action change from swapping in another reconstructor
altogether is printed too: how much the policy reads its grids at all.

    .venv/bin/python benchmarks/export_int8.py --policy checkpoints/gaudp_PlaceFood-rf_cpu \\
        --data HELDOUT_STORE [--part recon|policy] [--windows 16] [--inference-steps 10] \\
        [--other-recon CKPT] [--out results/efficiency/export_int8_PlaceFood-rf.json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._report import repo_path, store_report, write_report  # noqa: E402
from gaudp.errors import BadInputError  # noqa: E402
from gaudp.evaluate.open_loop import spaced_windows  # noqa: E402
from gaudp.export import export_policy, export_recon, stored_dtype  # noqa: E402
from gaudp.policy.checkpoint import (  # noqa: E402
    load_policy,
    read_meta,  # noqa: E402
    recorded_recon_path,
    resolve_checkpoint,
)
from gaudp.policy.policy import compute_grids  # noqa: E402
from gaudp.recon import checkpoint as recon_ckpt  # noqa: E402


def _quantiles(x: torch.Tensor) -> dict:
    x = x.flatten().double()
    q = torch.quantile(
        x[torch.randperm(len(x), generator=torch.Generator().manual_seed(0))[:1_000_000]],
        torch.tensor([0.5, 0.99], dtype=torch.float64),
    )
    return {"median": float(q[0]), "p99": float(q[1]), "max": float(x.max())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--policy", required=True, help="a GauDP checkpoint or export (its reconstructor is the A side)"
    )
    ap.add_argument("--data", required=True, help="an episode store of the policy's task (held-out seeds)")
    ap.add_argument(
        "--part", choices=("recon", "policy"), default="recon", help="which weights to store as int8"
    )
    ap.add_argument("--windows", type=int, default=16)
    ap.add_argument("--inference-steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--other-recon", default=None, help="another reconstructor, for scale (optional)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    if args.windows < 1:
        raise SystemExit(f"--windows: expected >= 1, got {args.windows}")
    ckpt = resolve_checkpoint(args.policy)
    if ckpt is None:
        raise SystemExit(f"--policy {args.policy}: no policy checkpoint there")
    recon_path = recorded_recon_path(read_meta(ckpt), ckpt)
    if recon_path is None or not recon_path.exists():
        raise SystemExit(f"--policy {args.policy}: names no reconstructor on this machine")
    recon_path = recon_ckpt.resolve(recon_path)
    part_path = recon_path if args.part == "recon" else ckpt
    stored_as = stored_dtype(recon_ckpt.read_meta(recon_path) if args.part == "recon" else read_meta(ckpt))
    if stored_as == "int8":
        raise SystemExit(f"--part {args.part}: {part_path} is int8 already; nothing to compare")
    recon_a = recon_ckpt.load_checkpoint(recon_path).model.eval()
    policy, _ = load_policy(ckpt, reconstructor=recon_a)
    with tempfile.TemporaryDirectory() as tmp:
        if args.part == "recon":
            int8_dir = export_recon(recon_path, Path(tmp) / "recon_int8", dtype="int8")
            recon_b = recon_ckpt.load_checkpoint(int8_dir).model.eval()
            policy_b = None
        else:
            int8_dir = export_policy(ckpt, Path(tmp) / "policy_int8", dtype="int8", recon=recon_path)
            recon_b = recon_a
            policy_b, _ = load_policy(int8_dir, reconstructor=recon_a)
        size_a = (part_path / "model.safetensors").stat().st_size
        size_b = (int8_dir / "model.safetensors").stat().st_size
    cfg = policy.cfg
    try:
        _, _, obs = spaced_windows(policy, args.data, args.windows)
    except BadInputError as e:
        raise SystemExit(f"--windows: {e.detail}") from None

    with torch.no_grad():
        grid = None
        if args.part == "recon":
            ga, gb = (
                compute_grids(recon_a, obs, cfg),
                compute_grids(recon_b, obs, cfg),
            )  # (B, To, V, 14, H, W)
            d = (ga - gb).abs()
            grid = {
                "means_mm": _quantiles(d[:, :, :, 0:3].norm(dim=3) * 1000.0),
                "opacity": _quantiles(d[:, :, :, 3]),
                "color": _quantiles(d[:, :, :, 11:14]),
            }

        def chunk(recon, seed: int, pol=policy) -> torch.Tensor:
            pol.set_reconstructor(recon)
            g = torch.Generator().manual_seed(seed)
            return pol.predict_chunk(obs, generator=g, num_inference_steps=args.inference_steps)

        a0, a1 = chunk(recon_a, 0), chunk(recon_a, 1)
        b0 = chunk(recon_b, 0, policy if policy_b is None else policy_b)
        other = (
            chunk(recon_ckpt.load_checkpoint(args.other_recon).model.eval(), 0) if args.other_recon else None
        )
    per_window = lambda x: x.abs().flatten(1).amax(1)  # noqa: E731  (B,) largest joint change in the chunk
    int8_change, noise_spread = per_window(a0 - b0), per_window(a0 - a1)
    run = {
        "part": args.part,
        "policy": repo_path(args.policy),
        "recon": repo_path(recon_path),
        f"{args.part}_stored_as": stored_as,
        "data": store_report(args.data),
        "windows": args.windows,
        "inference_steps": args.inference_steps,
        f"{args.part}_mb": {stored_as: size_a / 1e6, "int8": size_b / 1e6},
        **({"grid_abs_diff": grid} if grid else {}),
        "action_max_abs": {
            "int8_change_median": statistics.median(int8_change.tolist()),
            "other_noise_median": statistics.median(noise_spread.tolist()),
        },
    }
    if other is not None:
        run["action_max_abs"]["other_recon"] = repo_path(args.other_recon)
        run["action_max_abs"]["other_recon_median"] = statistics.median(per_window(a0 - other).tolist())
    ratio = run["action_max_abs"]["int8_change_median"] / max(
        run["action_max_abs"]["other_noise_median"], 1e-12
    )
    run["action_ratio"] = ratio
    name = "reconstructor" if args.part == "recon" else "policy"
    print(f"{name} {size_a / 1e6:.1f} MB {stored_as} -> {size_b / 1e6:.1f} MB int8")
    for k, v in (grid or {}).items():
        print(f"grid |diff| {k:9s} median {v['median']:.4g}  p99 {v['p99']:.4g}  max {v['max']:.4g}")
    print(
        f"action chunk, largest joint change per window (median of {args.windows}): int8 {name} vs "
        f"{stored_as} {run['action_max_abs']['int8_change_median']:.4g}, another noise "
        f"{run['action_max_abs']['other_noise_median']:.4g}; ratio {ratio:.3f} (goal < 0.1)"
    )
    if other is not None:
        print(
            f"  another reconstructor ({args.other_recon}): {run['action_max_abs']['other_recon_median']:.4g}"
        )
    write_report(args.out, run)


if __name__ == "__main__":
    main()
