"""Open-loop action error: a policy's predicted chunk for a stored demonstration's observation window, against
the actions the expert took there.

A closed-loop failure has two possible causes: the policy does not fit the demonstrations (a large error here,
on the training store or on held-out demos), or it fits them and drifts off their distribution once its own
actions choose what it sees next (a small error here and a low success rate). This separates the two; it runs
no simulator. The sampling noise is seeded per window, so two policies on one device meet the same noise.
"""

from __future__ import annotations

import statistics
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch.utils.data import default_collate

from gaudp.errors import BadInputError, MismatchError
from gaudp.evaluate.sources import check_inference_steps
from gaudp.types import ACTION, ARM_ACTION_DIM


@dataclass
class OpenLoopError:
    """Means over the windows: joint error is the L2 norm over an arm's 7 joint targets (rad), gripper the
    absolute error of its gripper command; both averaged over the Ta executed steps of each chunk."""

    store: str
    episodes: list[int]
    windows: int
    joint_rad: float
    joint_rad_median: float
    gripper: float
    joint_rad_per_arm: list[float]
    gripper_per_arm: list[float]

    def to_dict(self) -> dict:
        return asdict(self)


def demo_windows(policy, store, episodes: list[int] | None = None):
    """(store, episode ids, WindowDataset) of a store's demos as the policy reads them; a store of another arm
    count or an episode it lacks is a one-line error."""
    from gaudp.data import EpisodeStore, WindowDataset

    cfg = policy.cfg
    store = store if isinstance(store, EpisodeStore) else EpisodeStore.open(store)
    if store.spec.num_arms != cfg.num_arms:
        raise MismatchError(
            f"{store.path}: the store has {store.spec.num_arms} arms, the policy {cfg.num_arms}", field="data"
        )
    ids = list(range(len(store))) if episodes is None else list(episodes)
    bad = [e for e in ids if not 0 <= e < len(store)]
    if bad or not ids:
        raise BadInputError(
            f"episodes {bad or ids}: the store {store.path} has episodes 0..{len(store) - 1}",
            field="episode",
        )
    ds = WindowDataset(
        store,
        cfg.n_obs_steps,
        cfg.horizon,
        episodes=ids,
        image_size=cfg.image_size,
        extra_keys=cfg.variant.extra_keys,
    )
    return store, ids, ds


def spaced_windows(policy, store, windows: int, episodes: list[int] | None = None):
    """(store, episode ids, obs): `windows` evenly spaced windows of the store's demos as one observation batch
    (B = windows, the To steps the policy reads) on the policy's device."""
    if windows < 1:
        raise BadInputError(f"expected >= 1, got {windows}", field="windows")
    store, ids, ds = demo_windows(policy, store, episodes)
    if windows > len(ds):
        raise BadInputError(f"{store.path} has {len(ds)} windows, fewer than {windows}", field="windows")
    picks = torch.linspace(0, len(ds) - 1, windows).round().long().tolist()
    dev = next(policy.parameters()).device
    batch = default_collate([ds[i] for i in picks])
    return store, ids, {k: v.to(dev) for k, v in batch.items() if k != ACTION}


def joint_change_rad(a: torch.Tensor, b: torch.Tensor, arms: int) -> torch.Tensor:
    """Two action chunks (B, Ta, A*8) -> (B, A): the L2 norm over each arm's 7 joint targets (rad), averaged
    over the Ta steps."""
    d = (a.float() - b.float()).reshape(a.shape[0], a.shape[1], arms, ARM_ACTION_DIM)
    return d[..., :7].norm(dim=-1).mean(1)


def open_loop_error(
    policy,
    store,
    *,
    episodes: list[int] | None = None,
    every: int | None = None,
    inference_steps: int | None = None,
    seed: int = 0,
) -> OpenLoopError:
    """Every `every`-th window (default Ta: one per executed chunk) of the store's `episodes` (default all):
    the policy's Ta executed actions against the stored ones (the slice of the window a rollout executes).
    The policy is put in eval mode."""
    cfg = policy.cfg
    every = cfg.n_action_steps if every is None else every
    if every < 1:
        raise BadInputError(f"expected >= 1, got {every}", field="every")
    if inference_steps is not None:
        inference_steps = check_inference_steps(cfg, inference_steps)
    store, ids, ds = demo_windows(policy, store, episodes)
    dev = next(policy.parameters()).device
    start, ta, arms = cfg.action_start, cfg.n_action_steps, cfg.num_arms
    joint: list[torch.Tensor] = []  # (A,) per window
    grip: list[torch.Tensor] = []
    policy.eval()
    with torch.no_grad():
        for i in range(0, len(ds), every):
            batch = default_collate([ds[i]])
            obs = {k: v.to(dev) for k, v in batch.items() if k != ACTION}
            # on the CPU whatever the policy's device (as PolicySource's): the same noise on CPU and GPU
            g = torch.Generator().manual_seed(seed * 1_000_003 + i)
            kwargs = {"num_inference_steps": inference_steps} if cfg.head == "diffusion" else {}
            pred = policy.predict_chunk(obs, g, **kwargs).float().cpu()  # (1, Ta, A*8)
            want = batch[ACTION][:, start : start + ta].float()
            joint.append(joint_change_rad(pred, want, arms)[0])
            grip.append((pred - want).reshape(ta, arms, ARM_ACTION_DIM)[..., 7].abs().mean(0))
    j, gr = torch.stack(joint), torch.stack(grip)  # (N, A)
    per_window = j.mean(1).tolist()
    return OpenLoopError(
        store=str(Path(store.path)),
        episodes=ids,
        windows=len(per_window),
        joint_rad=float(j.mean()),
        joint_rad_median=float(statistics.median(per_window)),
        gripper=float(gr.mean()),
        joint_rad_per_arm=[float(v) for v in j.mean(0)],
        gripper_per_arm=[float(v) for v in gr.mean(0)],
    )
