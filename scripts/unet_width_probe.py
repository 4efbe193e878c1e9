"""How well DP's UNet alone fits a store's action windows at a given arm count and width.

The 3- and 4-arm `cpu` policies once levelled off 10-70x above the 2-arm ones. This probe isolates the UNet:
it conditions on the normalised state window only (no images), so a gap between arm counts here is the
action head's, not the data's. `--arms 0,1,1` copies arm 1 as a third arm (its state and actions), so the
3-arm task is exactly as hard as the 2-arm one and only the width of the problem grows.

    python scripts/unet_width_probe.py STORE --arms 0,1,1 --down-dims 64,128,256 --steps 3000

It prints the mean loss per 100 steps and, at the end, the loss on fresh windows by noise level: at high
noise (timesteps 30-99) the target is nearly the input, so a high loss there means the UNet cannot pass its
input window through. `--schedule` uses the trainer's warm-up and cosine (over the cpu preset's 8,000
steps); without it the learning rate is constant.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys

import torch
import torch.nn.functional as F

from gaudp.data import EpisodeStore, WindowDataset
from gaudp.data.normalizer import LimitsNormalizer
from gaudp.errors import BadInputError
from gaudp.policy.config import UnetConfig, make_policy_config
from gaudp.policy.diffusion import make_scheduler
from gaudp.policy.unet1d import ConditionalUnet1D
from gaudp.training.schedule import warmup_cosine

NOISE_BANDS = ((0, 10), (10, 30), (30, 100))


def arm_columns(arms: list[int], arm_dim: int) -> torch.Tensor:
    return torch.tensor([a * arm_dim + j for a in arms for j in range(arm_dim)])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("store", help="an episode store written by `gaudp-workbench collect`")
    ap.add_argument("--arms", default="0,1", help="the store's arms to use, in order; repeats copy an arm")
    ap.add_argument(
        "--down-dims", default="", help="UNet widths, e.g. 96,192,384 (default: the cpu preset's)"
    )
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument(
        "--schedule", action="store_true", help="the trainer's warm-up + cosine (cpu: 300, 8,000)"
    )
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    store = EpisodeStore.open(a.store)
    try:
        arms = [int(x) for x in a.arms.split(",")]
    except ValueError:
        raise BadInputError(f"--arms {a.arms!r}: expected comma-separated arm indices") from None
    if not arms or any(not 0 <= x < store.spec.num_arms for x in arms):
        raise BadInputError(f"--arms {a.arms!r}: {a.store} has arms 0..{store.spec.num_arms - 1}")
    cfg = make_policy_config("dp", "cpu", len(arms))
    unet_cfg = cfg.unet
    if a.down_dims:
        unet_cfg = UnetConfig(
            **{**dataclasses.asdict(cfg.unet), "down_dims": tuple(int(x) for x in a.down_dims.split(","))}
        )
    ds = WindowDataset(store, cfg.n_obs_steps, cfg.horizon, image_size=cfg.image_size)
    cols = arm_columns(arms, cfg.arm_dim)
    windows = [ds[i] for i in range(len(ds))]
    actions = torch.stack([w["action"] for w in windows])[..., cols]  # (N, H, A*8)
    states = torch.stack([w["state"] for w in windows])[..., cols]  # (N, To, A*8)
    norm = LimitsNormalizer().fit({"action": actions, "state": states})
    x_all, cond_all = norm.normalize("action", actions), norm.normalize("state", states).flatten(1)

    torch.manual_seed(a.seed)
    unet = ConditionalUnet1D(cfg.action_dim, cond_all.shape[1], unet_cfg)
    noise_sched = make_scheduler(cfg.diffusion)
    opt = torch.optim.AdamW(unet.parameters(), lr=a.lr)
    lr_sched = torch.optim.lr_scheduler.LambdaLR(opt, warmup_cosine(300, 8000)) if a.schedule else None
    g = torch.Generator().manual_seed(a.seed)

    def batch(n: int, t_lo: int = 0, t_hi: int = 100):
        idx = torch.randint(0, len(x_all), (n,), generator=g)
        x0, noise = x_all[idx], torch.randn(x_all[idx].shape, generator=g)
        t = torch.randint(t_lo, t_hi, (n,), generator=g)
        return noise_sched.add_noise(x0, noise, t), t, cond_all[idx], noise

    print(f"arms {arms}, down_dims {unet_cfg.down_dims}, {len(x_all)} windows", flush=True)
    losses = []
    for step in range(a.steps):
        xt, t, c, noise = batch(32)
        loss = F.mse_loss(unet(xt, t, c), noise)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if lr_sched is not None:
            lr_sched.step()
        losses.append(loss.item())
        if (step + 1) % 100 == 0:
            print(f"steps {step - 98:>5}-{step + 1}: loss {statistics.mean(losses[-100:]):.4f}", flush=True)
    with torch.no_grad():
        for lo, hi in NOISE_BANDS:
            xt, t, c, noise = batch(512, lo, hi)
            print(f"timesteps {lo}-{hi - 1}: loss {F.mse_loss(unet(xt, t, c), noise).item():.4f}")


if __name__ == "__main__":
    try:
        main()
    except BadInputError as e:
        sys.exit(f"error: {e}")
