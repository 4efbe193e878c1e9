"""A DDPM-10 chunk's ten passes of the 1-D UNet at batch 1, as sampling runs them vs as training would, same run.

Sampling (gaudp.policy.unet1d): every FiLM layer's global part comes from a cache made once per chunk (timed), and
the convolutions run as im2col matmuls (no autograd). Training's path: one fused Linear per FiLM layer and
PyTorch's convolution, which at batch 1 picks its native kernel. The UNet is the preset's DP/GauDP UNet for
the given arm count (random weights: the cost does not depend on them). The two paths take turns; the
medians and their ratio are printed, with the largest output difference.

    .venv/bin/python benchmarks/unet_sampling.py [--preset cpu] [--arms 2] [--repeats 20]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._medians import print_medians  # noqa: E402
from gaudp.policy import build_policy, make_policy_config  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="cpu", choices=["tiny", "cpu", "paper"])
    ap.add_argument("--arms", type=int, default=2, choices=[2, 3, 4])
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = make_policy_config("gaudp", args.preset, args.arms)
    unet = build_policy(cfg).unet.requires_grad_(False).eval()
    g_dim = unet.down[0][0].cond_encoder[1].in_features - unet.step_embed_dim
    x, g = torch.randn(1, cfg.horizon, cfg.action_dim), torch.randn(1, g_dim)

    passes = 10  # one DDPM-10 chunk; the sampling path builds its FiLM cache once for it

    def training_path() -> torch.Tensor:
        with torch.enable_grad():  # autograd on: torch's convolution, the fused FiLM Linear
            for _ in range(passes):
                y = unet(x, 7, g)
        return y

    def sampling_path() -> torch.Tensor:
        with torch.no_grad():
            cache = unet.film_cache(g)
            for _ in range(passes):
                y = unet(x, 7, film_cache=cache)
        return y

    paths = {
        "training path (fused FiLM, torch conv)": training_path,
        "sampling path (FiLM cache, matmul conv)": sampling_path,
    }
    times: dict[str, list[float]] = {k: [] for k in paths}
    for f in paths.values():
        f()
    for _ in range(args.repeats):
        for k, f in paths.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    diff = (training_path() - sampling_path()).abs().max().item()
    print(
        f"{passes} UNet passes, {args.preset} preset, {args.arms} arms (global condition {g_dim}), batch 1, 1 thread"
    )
    old, new = print_medians(times, lambda v: f"{1000 * v:7.2f} ms")
    print(f"  ratio (sampling / training path): {new / old:.3f}; largest output difference {diff:.2e}")


if __name__ == "__main__":
    main()
