"""reconstruct() latency per observation at the `cpu` preset for 2, 3 and 4 views, against the policy step.

Baseline measured in the same run: the plain DP policy's predict_chunk at the `cpu` preset with the same
number of cameras. GauDP reconstructs each of the To observation steps of a chunk, so the share printed
is To * t_recon / (To * t_recon + t_dp). Goal: <= 100 ms per 3-view observation on this CPU.

With the transformer blocks in bfloat16 (--recon-dtype; auto = bfloat16 where native, as rollouts run
them), the float32 model is timed beside it.

    .venv/bin/python benchmarks/recon_speed.py [--threads N] [--repeats R] [--recon CKPT] [--recon-dtype auto]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch

from gaudp.choices import TRUNK_DTYPE_CHOICES
from gaudp.config import preset
from gaudp.recon import ReconConfig, ReconModel, reconstruct
from gaudp.recon.model import resolve_trunk_dtype, trunk_dtype_name


def _time(fn, repeats: int) -> float:
    for _ in range(2):
        fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def _policy_baseline(views: int, repeats: int):
    """Median predict_chunk seconds of the cpu-preset DP policy with `views` cameras, and its To."""
    from gaudp.policy.config import make_policy_config
    from gaudp.policy.policy import build_policy
    from gaudp.types import OBS_RGB, OBS_STATE

    cfg = make_policy_config("dp", "cpu", num_arms=views)
    policy = build_policy(cfg).eval()
    d = views * cfg.arm_dim  # the normalizer's ranges only scale numbers; random ones time the same
    policy.normalizer.fit({"state": torch.rand(64, d) * 2 - 1, "action": torch.rand(64, d) * 2 - 1})
    g = torch.Generator().manual_seed(0)
    obs = {
        OBS_RGB: torch.rand(1, cfg.n_obs_steps, views, 3, cfg.image_height, cfg.image_width, generator=g),
        OBS_STATE: torch.zeros(1, cfg.n_obs_steps, views * cfg.arm_dim),
    }
    return _time(
        lambda: policy.predict_chunk(obs, generator=torch.Generator().manual_seed(0)), repeats
    ), cfg.n_obs_steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument(
        "--recon", default=None, help="a trained checkpoint (e.g. the slim one) instead of the preset"
    )
    ap.add_argument(
        "--recon-dtype",
        default="auto",
        choices=TRUNK_DTYPE_CHOICES,
        help="the transformer blocks' dtype (gaudp.recon.model.ReconModel.set_trunk_dtype)",
    )
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.recon:
        from gaudp.recon.checkpoint import load_checkpoint

        model, what = load_checkpoint(args.recon).model.eval(), args.recon
    else:
        torch.manual_seed(0)
        model, what = ReconModel(preset(ReconConfig, "cpu")).eval(), "recon cpu preset"
    cfg = model.cfg
    dtype = resolve_trunk_dtype(args.recon_dtype, "cpu")
    fp32_model = None
    if dtype != torch.float32:
        fp32_model = copy.deepcopy(model)
        model.set_trunk_dtype(dtype)
    print(
        f"{what}: {cfg.image_height}x{cfg.image_width}, patch {cfg.patch_size}, head channels {cfg.head_channels}, "
        f"{model.num_parameters() / 1e6:.2f} M params, torch threads {torch.get_num_threads()}"
    )
    K = torch.tensor(
        [
            [cfg.image_width / 2, 0, cfg.image_width / 2],
            [0, cfg.image_width / 2, cfg.image_height / 2],
            [0, 0, 1.0],
        ]
    )
    for v in (2, 3, 4):
        images = torch.rand(
            1, v, 3, cfg.image_height, cfg.image_width, generator=torch.Generator().manual_seed(v)
        )
        Kv = K.expand(1, v, 3, 3)
        t = _time(lambda images=images, Kv=Kv: reconstruct(model, images, Kv), args.repeats)
        line = (
            f"views {v}: reconstruct {t * 1000:7.1f} ms per observation, blocks in {trunk_dtype_name(dtype)} "
            f"(goal <= 100 ms: {'met' if t <= 0.1 else 'NOT met'})"
        )
        if fp32_model is not None:
            t32 = _time(lambda images=images, Kv=Kv: reconstruct(fp32_model, images, Kv), args.repeats)
            line += f" | float32 {t32 * 1000:7.1f} ms ({t32 / t:.2f}x)"
        try:
            t_dp, to = _policy_baseline(v, max(3, args.repeats // 3))
            share = to * t / (to * t + t_dp)
            line += (
                f" | DP predict_chunk {t_dp * 1000:7.1f} ms; GauDP chunk = To={to} reconstructions + policy: "
                f"recon share {share:.0%}, ratio recon/DP {to * t / t_dp:.2f}"
            )
        except Exception as e:  # noqa: BLE001 - the baseline is another room's code; report, do not hide
            line += f" | policy baseline unavailable ({type(e).__name__}: {e})"
        print(line)


if __name__ == "__main__":
    main()
