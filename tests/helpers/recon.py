"""Reconstructor test helpers: batches of a random textured plane rendered at known poses, and a tiny model."""

from __future__ import annotations

import numpy as np
import torch

from gaudp.config import preset
from gaudp.recon.config import ReconConfig
from gaudp.recon.data import ReconBatch, relative_poses
from gaudp.recon.model import ReconModel
from gaudp.recon.scenes import look_at
from gaudp.splat import rasterize
from gaudp.types import Camera, Gaussians


def plane_scene(gen: torch.Generator, n: int = 48):
    """A textured plane of Gaussians (z = 0, world frame): the ground truth that the batch images show."""
    ij = torch.stack(
        torch.meshgrid(torch.linspace(-0.6, 0.6, n), torch.linspace(-0.6, 0.6, n), indexing="ij"), -1
    )
    means = torch.cat([ij.reshape(-1, 2), torch.zeros(n * n, 1)], 1)
    coarse = torch.rand(1, 3, n // 6, n // 6, generator=gen)
    colors = (
        torch.nn.functional.interpolate(coarse, size=(n, n), mode="bilinear")[0]
        .permute(1, 2, 0)
        .reshape(-1, 3)
    )
    N = n * n
    quats = torch.tensor([1.0, 0, 0, 0]).expand(N, 4)
    scales = torch.tensor([0.015, 0.015, 0.002]).expand(N, 3)
    return Gaussians(means, quats, scales, torch.full((N,), 0.95), colors)


def plane_batch(cfg: ReconConfig, gen: torch.Generator, B: int = 1, V: int = 2, R: int = 3) -> ReconBatch:
    """Views of a random textured plane rendered by our rasterizer at known poses (3-D consistent)."""
    H, W = cfg.image_height, cfg.image_width
    K = torch.tensor([[30.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]]).expand(B, R, 3, 3)
    rgbs, depths, rels = [], [], []
    for _ in range(B):
        a0 = float(torch.rand(1, generator=gen)) * 6.28
        poses = np.stack(
            [
                look_at(np.array([np.cos(a), np.sin(a), 0.8]), np.zeros(3))
                for a in np.linspace(a0, a0 + 0.6, R)
            ]
        )
        gt = rasterize(plane_scene(gen), Camera(K[0], torch.from_numpy(poses).float(), W, H), W, H)
        rgbs.append(gt.rgb[0].permute(0, 3, 1, 2))
        depths.append(torch.where(gt.alpha[0] > 0.5, gt.depth[0], torch.zeros_like(gt.depth[0])))
        rels.append(torch.from_numpy(relative_poses(poses)))
    rgb, depth, rel = torch.stack(rgbs), torch.stack(depths), torch.stack(rels)
    return ReconBatch(rgb[:, :V], K[:, :V], rgb, depth, K, rel, rel[:, :V], R - V)


class RandomBatches:
    """A new synthetic batch per call, drawn from the trainer's generator (so resuming must restore it)."""

    def __init__(self, cfg: ReconConfig) -> None:
        self.cfg = cfg

    def sample(self, batch_size: int, gen: torch.Generator) -> ReconBatch:
        return plane_batch(self.cfg, gen, B=batch_size)


def tiny_model_and_batch(seed: int = 1, B: int = 1) -> tuple[ReconConfig, ReconModel, ReconBatch]:
    """A tiny-preset model under torch seed 0 and a plane batch from generator `seed`: the loss tests' start."""
    torch.manual_seed(0)
    cfg = preset(ReconConfig, "tiny")
    model = ReconModel(cfg)
    return cfg, model, plane_batch(cfg, torch.Generator().manual_seed(seed), B=B)
