"""Policy test helpers: batches of the right shapes, the real reconstructor at the tiny preset and a tiny real
DP run."""

from __future__ import annotations

import torch

from gaudp.policy.config import PolicyConfig
from gaudp.recon.config import ReconConfig
from gaudp.recon.model import ReconModel
from gaudp.types import (
    ACTION,
    OBS_DEPTH,
    OBS_K,
    OBS_RGB,
    OBS_STATE,
    OBS_WORLD_FROM_CAM,
)


def tiny_reconstructor(seed: int = 0, image_size: tuple[int, int] | None = None) -> ReconModel:
    """The real reconstructor at the tiny preset (its input is the tiny policy's 32 x 40 image unless
    `image_size` says otherwise), randomly initialised from `seed`, in eval mode. Its pose head's last layer,
    which training starts at zero (every pose the identity), is set to a bias of a turn of about 17 degrees
    about the optical axis and a 30 cm shift, plus small random weights, so each view reports a pose of its
    own (from its own tokens) in meta["cam0_from_cam"], far from view 0's frame."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        size = {} if image_size is None else {"image_height": image_size[0], "image_width": image_size[1]}
        model = ReconModel(ReconConfig(**size)).eval()
        with torch.no_grad():
            last = model.pose_head.mlp[-1]
            last.bias.copy_(torch.tensor([0.0, 0.3, 0, 0, 1, 0, 0.3, 0, 0.05]))
            last.weight.normal_(0.0, 0.05)
    return model


def make_batch(
    cfg: PolicyConfig, batch_size: int = 4, seed: int = 0, depth: bool = False
) -> dict[str, torch.Tensor]:
    """Random tensors of the exact batch shapes (B, To, V, ...), with cameras looking at the table."""
    g = torch.Generator().manual_seed(seed)
    b, to, h, v = batch_size, cfg.n_obs_steps, cfg.horizon, cfg.num_arms
    H, W = cfg.image_size
    K = torch.tensor([[W * 0.8, 0, W / 2], [0, W * 0.8, H / 2], [0, 0, 1.0]])
    pose = torch.eye(4)
    pose[:3, :3] = torch.tensor([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])  # looking straight down
    poses = pose.repeat(v, 1, 1)
    poses[:, 0, 3] = torch.linspace(-0.3, 0.3, v)
    poses[:, 2, 3] = 1.0
    batch = {
        OBS_RGB: torch.rand(b, to, v, 3, H, W, generator=g),
        OBS_STATE: torch.randn(b, to, cfg.action_dim, generator=g),
        ACTION: torch.randn(b, h, cfg.action_dim, generator=g),
        OBS_K: K.expand(b, to, v, 3, 3).clone(),
        OBS_WORLD_FROM_CAM: poses.expand(b, to, v, 4, 4).clone(),
    }
    if depth:
        batch[OBS_DEPTH] = 0.7 + 0.3 * torch.rand(b, to, v, H, W, generator=g)
    return batch


def tiny_dp(store, out, steps: int = 2, **kw):
    """A real DP run at the tiny preset on LiftBarrier-rf, on the CPU, in-process: the run the reliability tests
    damage, resume and reload; `kw` goes to train_from_store (e.g. seed)."""
    from gaudp.policy.run import train_from_store

    return train_from_store(
        "dp",
        "LiftBarrier-rf",
        store,
        preset_name="tiny",
        device="cpu",
        out=out,
        steps=steps,
        progress=False,
        **kw,
    )
