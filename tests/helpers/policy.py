"""Policy test helpers: batches of the right shapes, a tiny real reconstructor and a tiny real DP run."""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

from gaudp.policy.config import PolicyConfig
from gaudp.recon.model import quat_mul
from gaudp.types import (
    ACTION,
    OBS_DEPTH,
    OBS_K,
    OBS_RGB,
    OBS_STATE,
    OBS_WORLD_FROM_CAM,
    Gaussians,
    rotmat_to_quat,
)


class ConvReconstructor(nn.Module):
    """A few convs per view plus a cross-view mean: RGB (B, V, 3, H, W), K -> pixel-aligned Gaussians.

    Means lie on each pixel's ray (K^-1 [u, v, 1]) at a predicted depth in the view's own camera frame,
    then move into view 0's frame by a fixed relative pose per view (a stand-in for the real model's
    pose head: view v is turned 15 v degrees about y and shifted 0.2 v m), which meta["cam0_from_cam"]
    reports as the real model does. Real and differentiable, not constant.
    """

    def __init__(self, hidden: int = 8) -> None:
        super().__init__()
        self.enc = nn.Sequential(
            nn.Conv2d(3, hidden, 3, padding=1), nn.ReLU(), nn.Conv2d(hidden, hidden, 3, padding=1)
        )
        self.head = nn.Conv2d(2 * hidden, 1 + 1 + 3 + 4 + 3, 1)

    def forward(self, images: torch.Tensor, K: torch.Tensor) -> Gaussians:
        b, v, _, h, w = images.shape
        f = self.enc(images.flatten(0, 1)).unflatten(0, (b, v))
        f = torch.cat([f, f.mean(dim=1, keepdim=True).expand_as(f)], dim=2)
        out = self.head(f.flatten(0, 1)).unflatten(0, (b, v)).permute(0, 1, 3, 4, 2)  # (B, V, H, W, 12)
        depth = 0.5 + torch.nn.functional.softplus(out[..., 0])
        ys, xs = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
        pix = torch.stack([xs, ys, torch.ones_like(xs)], -1).to(images)
        rays = torch.einsum("bvij,hwj->bvhwi", torch.linalg.inv(K), pix)
        quats = torch.nn.functional.normalize(out[..., 5:9] + torch.tensor([1.0, 0, 0, 0]), dim=-1)
        poses = relative_poses(v).to(images).expand(b, v, 4, 4)
        g = Gaussians(
            means=rays * depth[..., None],
            quats=quats,
            scales=torch.exp(out[..., 2:5] - 5.0),
            opacities=torch.sigmoid(out[..., 1]),
            colors=torch.sigmoid(out[..., 9:12]),
            frame="cam0",
        )
        # each view's own-frame Gaussians moved into view 0's frame
        R, t = poses[..., :3, :3], poses[..., :3, 3]
        means = torch.einsum("bvij,bvhwj->bvhwi", R, g.means) + t[:, :, None, None]
        qR = rotmat_to_quat(R)[:, :, None, None].expand_as(g.quats)
        return dataclasses.replace(
            g,
            means=means,
            quats=quat_mul(qR, g.quats),
            meta={"cam0_from_cam": poses, "poses_estimated": True},
        )


def relative_poses(v: int) -> torch.Tensor:
    """(V, 4, 4) cam0_from_cam_v: view v turned 15 v degrees about y and shifted 0.2 v m along x."""
    out = torch.eye(4).repeat(v, 1, 1)
    for i in range(v):
        a = math.radians(15.0 * i)
        out[i, 0, 0], out[i, 0, 2], out[i, 2, 0], out[i, 2, 2] = (
            math.cos(a),
            math.sin(a),
            -math.sin(a),
            math.cos(a),
        )
        out[i, 0, 3] = 0.2 * i
    return out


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
