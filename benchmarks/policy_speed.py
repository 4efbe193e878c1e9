"""Policy speed at a preset: training step time and inference latency (DDPM-100, DDPM-10, DDIM-10) for DP,
LargeDP (DP widened to GauDP-full's parameter count), GauDP (its frozen reconstructor included: gaudp.recon's
model at the same preset, or a trained one with --recon) and DP3, and the 2-D / 3-D Dense Policies (one
coarse-to-fine expansion per call), on random data.

Prints seconds (training: minimum over repeats after a warm-up; inference: medians; in both the policies take
turns, so that load on a shared machine hits them alike) and GauDP/DP and Dense/DP ratios measured in this same run.
Goal: GauDP's policy-call rate >= 0.9x DP's (the paper: 1.28 vs 1.49 calls/s = 0.86x).
With --out FILE the run is also written as JSON; `gaudp-workbench results DIR` renders every
policy_speed*.json under DIR as the efficiency table (results/efficiency/ holds the committed one).
Usage: .venv/bin/python benchmarks/policy_speed.py [--preset cpu] [--threads 1] [--batch-size 32] [--recon CKPT]
       [--recon-dtype auto] [--methods dp,dp/large,gaudp] [--out results/efficiency/policy_speed_cpu.json]
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gaudp.choices import TRUNK_DTYPE_CHOICES  # noqa: E402
from gaudp.config import preset  # noqa: E402
from gaudp.policy import build_policy, count_parameters, make_policy_config  # noqa: E402
from gaudp.policy.cache import needs_cache  # noqa: E402
from gaudp.policy.diffusion import flush_denormals  # noqa: E402
from gaudp.recon.model import resolve_trunk_dtype, trunk_dtype_name  # noqa: E402
from gaudp.training import resolve_device  # noqa: E402
from gaudp.types import ACTION, OBS_DEPTH, OBS_K, OBS_RGB, OBS_STATE, OBS_WORLD_FROM_CAM  # noqa: E402
from gaudp.variants import variant_named  # noqa: E402

METHODS = ("dp", "dp/large", "gaudp", "dp3", "dense2d", "dense3d")  # variant names (gaudp.variants)
# per action head: the timed calls, each (sampler, denoising steps), or None for the head's own single pass
CALLS = {
    "diffusion": {"encode": None, "ddpm100": ("ddpm", 100), "ddpm10": ("ddpm", 10), "ddim10": ("ddim", 10)},
    "dense": {"encode": None, "dense": None},
}
CALL_LABELS = {"ddpm100": "DDPM-100", "ddpm10": "DDPM-10", "ddim10": "DDIM-10", "dense": "expansion"}


def make_batch(cfg, b: int, device) -> dict:
    g = torch.Generator().manual_seed(0)
    to, v, (h, w) = cfg.n_obs_steps, cfg.num_arms, cfg.image_size
    K = torch.tensor([[w * 0.8, 0, w / 2], [0, w * 0.8, h / 2], [0, 0, 1.0]])
    pose = torch.eye(4)
    pose[:3, :3] = torch.tensor([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    pose[2, 3] = 1.0
    batch = {
        OBS_RGB: torch.rand(b, to, v, 3, h, w, generator=g),
        OBS_STATE: torch.randn(b, to, cfg.action_dim, generator=g),
        ACTION: torch.randn(b, cfg.horizon, cfg.action_dim, generator=g),
        OBS_K: K.expand(b, to, v, 3, 3).clone(),
        OBS_WORLD_FROM_CAM: pose.expand(b, to, v, 4, 4).clone(),
        OBS_DEPTH: 0.6 + 0.4 * torch.rand(b, to, v, h, w, generator=g),
    }
    return {k: t.to(device) for k, t in batch.items()}


def best_of(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return min(times)


def make_recon(preset_name: str, device, path: str | None = None):
    """The preset's reconstructor (random weights: speed does not depend on them), or a trained checkpoint,
    e.g. the slim one the shipped GauDP uses (narrower heads than the preset's)."""
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel

    if path:
        from gaudp.recon.checkpoint import load_checkpoint

        return load_checkpoint(path, device=device).model
    torch.manual_seed(0)
    return ReconModel(preset(ReconConfig, preset_name)).to(device)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="cpu")
    ap.add_argument(
        "--methods",
        default=",".join(METHODS),
        help="comma-separated variant names, e.g. dp,dp/large,gaudp (dp is always timed)",
    )
    ap.add_argument("--arms", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--inference-repeats", type=int, default=7, help="median over this many calls per kind")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--out", default=None, help="also write the run as JSON to this file")
    ap.add_argument(
        "--keep-denormals",
        action="store_true",
        help="leave subnormal floats on (rollouts flush them; see gaudp.policy.diffusion.flush_denormals)",
    )
    ap.add_argument(
        "--recon", default=None, help="GauDP's reconstructor checkpoint (default: the preset's, random)"
    )
    ap.add_argument(
        "--recon-dtype",
        default="auto",
        choices=TRUNK_DTYPE_CHOICES,
        help="GauDP's reconstructor blocks (auto: bfloat16 where native, as rollouts run them); "
        "when not float32, a float32 GauDP is timed beside it as gaudp_fp32",
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    flushed = False if args.keep_denormals else flush_denormals()
    dev = resolve_device(args.device)
    trunk_dtype = resolve_trunk_dtype(args.recon_dtype, dev)
    results, loaded, steps = {}, {}, {}
    methods = ["dp", *(m for m in dict.fromkeys(args.methods.split(",")) if m and m != "dp")]
    variants = {m: variant_named(m) for m in methods}  # a bad name fails here, before any timing
    for kind, v in variants.items():  # keyed by variant name (dp/large); v.kind is the policy kind
        torch.manual_seed(0)
        cfg = make_policy_config(v.kind, args.preset, args.arms, v.ablation)
        recon = make_recon(args.preset, dev, args.recon) if v.uses_gaussians else None
        policy = build_policy(cfg, recon).to(dev)
        batch = make_batch(cfg, args.batch_size, dev)
        one = {k: v[:1] for k, v in batch.items()}
        policy.fit_normalizer([batch])
        opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)

        def step(policy=policy, batch=batch, opt=opt):
            loss, _ = policy.compute_loss(batch, torch.Generator().manual_seed(0))
            opt.zero_grad()
            loss.backward()
            opt.step()

        policy.train()
        r = {"params": count_parameters(policy)}
        if v.uses_gaussians:  # GauDP-full: the policy and the reconstructor it calls
            r["params_full"] = sum(p.numel() for p in policy.parameters())
        if needs_cache(policy):
            # what the trainer does: grids / clouds cached once per frame (gaudp.policy.cache)
            r["train_step_uncached_s"] = best_of(step, 1)
            with torch.no_grad():
                derived = {k: v.half().float() for k, v in policy.derived_inputs(batch).items()}
            batch = {**batch, **derived}
        steps[kind] = lambda b=batch, step=step: step(batch=b)
        results[kind] = r
        loaded[kind] = (policy, one)
    # training: the methods take turns within each repeat (the first round a warm-up), as inference does below,
    # so a load spike on a shared machine hits them alike; the minimum over repeats is each one's step time
    train_times = {k: [] for k in steps}
    for rep in range(args.repeats + 1):
        for kind, fn in steps.items():
            t0 = time.perf_counter()
            fn()
            if torch.cuda.is_available():
                torch.cuda.synchronize()
            if rep:
                train_times[kind].append(time.perf_counter() - t0)
    for kind, (policy, one) in list(loaded.items()):
        r = results[kind]
        r["train_step_s"] = min(train_times[kind])
        policy.eval()
        if variants[kind].uses_gaussians and trunk_dtype != torch.float32:  # every GauDP as rollouts run it
            if kind == "gaudp":  # and GauDP itself in float32 beside it
                loaded["gaudp_fp32"] = (copy.deepcopy(policy), one)
                results["gaudp_fp32"] = dict(r)
            policy.reconstructor.set_trunk_dtype(trunk_dtype)
        unc = f" (uncached {r['train_step_uncached_s']:.2f} s)" if "train_step_uncached_s" in r else ""
        print(
            f"{kind:10s} params {r['params'] / 1e6:7.2f} M  train step {r['train_step_s']:.3f} s{unc}",
            flush=True,
        )
    # inference: the kinds take turns within each repeat, so load on a shared machine hits them alike; a dense
    # policy has no sampler, so its one call ("dense": one expansion) is what each DP protocol is compared with
    times = {(k, c): [] for k, (policy, _) in loaded.items() for c in CALLS[policy.cfg.head]}
    with torch.inference_mode():
        for rep in range(args.inference_repeats + 1):  # the first round is a warm-up
            for c in dict.fromkeys(c for _, c in times):
                for kind, (policy, one) in loaded.items():
                    if (kind, c) not in times:
                        continue
                    how = CALLS[policy.cfg.head][c]
                    t0 = time.perf_counter()
                    if c == "encode":
                        policy.encode(one)
                    elif how is None:
                        policy.predict_chunk(one, torch.Generator().manual_seed(0))
                    else:
                        policy.predict_chunk(
                            one, torch.Generator().manual_seed(0), num_inference_steps=how[1], sampler=how[0]
                        )
                    if rep:
                        times[(kind, c)].append(time.perf_counter() - t0)
    for (kind, c), v in times.items():
        results[kind]["encode_s" if c == "encode" else f"chunk_{c}_s"] = statistics.median(v)
    for kind, r in results.items():
        chunks = "  ".join(
            f"{label} {r[f'chunk_{c}_s']:.3f} s" for c, label in CALL_LABELS.items() if f"chunk_{c}_s" in r
        )
        print(f"{kind:10s} encode {r['encode_s'] * 1e3:6.1f} ms  {chunks} (medians)", flush=True)
    dp, ratios = results["dp"], {}
    if "gaudp" in results:
        g = results["gaudp"]
        ratios |= {
            "gaudp_over_dp_train_step_time": g["train_step_s"] / dp["train_step_s"],
            "gaudp_over_dp_calls_per_s_ddpm100": dp["chunk_ddpm100_s"] / g["chunk_ddpm100_s"],
            "gaudp_over_dp_calls_per_s_ddpm10": dp["chunk_ddpm10_s"] / g["chunk_ddpm10_s"],
            "gaudp_over_dp_calls_per_s_ddim10": dp["chunk_ddim10_s"] / g["chunk_ddim10_s"],
        }
    for kind in (k for k, v in variants.items() if v.head == "dense"):
        d = results[kind]
        ratios[f"{kind}_over_dp_train_step_time"] = d["train_step_s"] / dp["train_step_s"]
        for c in ("ddpm100", "ddpm10", "ddim10"):
            ratios[f"{kind}_over_dp_calls_per_s_vs_dp_{c}"] = dp[f"chunk_{c}_s"] / d["chunk_dense_s"]
    if "dp/large" in results:
        big = results["dp/large"]
        ratios["large_over_dp_train_step_time"] = big["train_step_s"] / dp["train_step_s"]
        for c in ("ddpm100", "ddpm10"):
            ratios[f"large_over_dp_calls_per_s_{c}"] = dp[f"chunk_{c}_s"] / big[f"chunk_{c}_s"]
    if "gaudp_fp32" in results:
        ratios["gaudp_fp32_over_dp_calls_per_s_ddpm100"] = (
            dp["chunk_ddpm100_s"] / results["gaudp_fp32"]["chunk_ddpm100_s"]
        )
    for k, v in ratios.items():
        print(f"{k}: {v:.3f}")
    if "gaudp" in results:
        r = ratios["gaudp_over_dp_calls_per_s_ddpm100"]
        print(
            f"goal GauDP call rate >= 0.9x DP's (DDPM-100, reconstructor blocks in {trunk_dtype_name(trunk_dtype)}): "
            f"{'met' if r >= 0.9 else 'NOT met'} ({r:.3f}x)"
        )
    run = {
        "benchmark": "policy_speed",
        "device": str(dev),
        "threads": args.threads,
        "preset": args.preset,
        "arms": args.arms,
        "batch_size": args.batch_size,
        "recon": args.recon or f"{args.preset} preset",
        "flush_denormals": flushed,
        "recon_dtype": trunk_dtype_name(trunk_dtype),
        "results": results,
        "ratios": ratios,
    }
    print(json.dumps(run))
    if args.out:
        from gaudp.io import atomic_write_text

        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out, json.dumps(run, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
