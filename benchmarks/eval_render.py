"""Rendering in an evaluation rollout: every camera at every step vs only what the policy reads, same run.

An unrecorded rollout of a policy (To 3, Ta 6) renders its agents' cameras at the steps whose observation
enters a prediction (half of them) and leaves the global camera out; a recorded one renders every camera
at every step, which is what every rollout did before. Both modes run the same seed with the same policy
(a `tiny` DP with a fitted normaliser: the rendering pattern depends on To and Ta only), take turns, and
must execute the same actions. Reports the median render seconds per episode of each and the ratio.

    .venv/bin/python benchmarks/eval_render.py [--task TakePhoto-rf] [--steps 120] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._medians import print_medians  # noqa: E402
from gaudp.evaluate import PolicySource, RolloutConfig, agent_cameras, rollout  # noqa: E402
from gaudp.policy import build_policy, make_policy_config  # noqa: E402
from gaudp.sim import TASKS, make_env  # noqa: E402
from gaudp.types import ACTION, OBS_STATE  # noqa: E402


def tiny_policy(num_arms: int):
    torch.manual_seed(0)
    cfg = make_policy_config("dp", "tiny", num_arms)
    policy = build_policy(cfg)
    g = torch.Generator().manual_seed(0)
    d = num_arms * 8
    policy.fit_normalizer(
        [],
        {OBS_STATE: torch.rand(64, d, generator=g) * 2 - 1, ACTION: torch.rand(64, d, generator=g) * 2 - 1},
    )
    return policy.eval()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="TakePhoto-rf", choices=sorted(TASKS))
    ap.add_argument("--steps", type=int, default=120, help="env steps per rollout")
    ap.add_argument("--repeats", type=int, default=3, help="rollouts per mode (the median is reported)")
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    spec = TASKS[args.task]
    env = make_env(args.task, profile="fast", render=True)
    source = PolicySource(tiny_policy(spec.num_arms), agent_cameras(args.task))
    modes = {"every camera, every step": True, "the policy's cameras at its steps": False}
    render_s: dict[str, list[float]] = {m: [] for m in modes}
    actions: dict[str, np.ndarray] = {}
    rollout(env, source, args.seed, RolloutConfig(max_steps=6, record_frames=True))  # first-render warm-up
    for _ in range(args.repeats):
        for mode, record in modes.items():
            rec = rollout(env, source, args.seed, RolloutConfig(max_steps=args.steps, record_frames=record))
            render_s[mode].append(rec.meta["timings"]["render_s"])
            actions[mode] = np.stack([s.action for s in rec.steps])
    env.close()
    a, b = actions.values()
    if not np.array_equal(a, b):
        raise SystemExit("the two modes executed different actions: rendering changed what the policy saw")
    print(f"{args.task}: {len(spec.camera_names)} cameras, {spec.num_arms} agent cameras, {args.steps} steps")
    every, policy = print_medians(
        render_s, lambda v: f"render {v:7.3f} s per rollout ({1000 * v / args.steps:5.1f} ms per env step)"
    )
    print(f"  ratio (policy's / every): {policy / every:.3f}; the same actions in both modes")


if __name__ == "__main__":
    main()
