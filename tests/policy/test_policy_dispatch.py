"""Dispatch: agent i gets exactly the Gaussians made from view i's pixels, in grid order."""

from __future__ import annotations

import torch
from policy_testkit import ConvReconstructor, make_batch

from gaudp.policy import dispatch, gaussian_grid, make_policy_config, reconstruct_grids
from gaudp.policy.dispatch import GRID_CHANNEL_NAMES
from gaudp.types import OBS_K, OBS_RGB, OBS_WORLD_FROM_CAM, Gaussians


def _tagged(b=2, v=3, h=4, w=5) -> Gaussians:
    # each Gaussian's mean encodes (view, row, col), so any permutation would show
    vv, rr, cc = torch.meshgrid(torch.arange(v), torch.arange(h), torch.arange(w), indexing="ij")
    means = torch.stack([vv, rr, cc], -1).float().expand(b, v, h, w, 3).clone()
    means[..., 0] += 10 * torch.arange(b).view(b, 1, 1, 1)
    return Gaussians(
        means=means,
        quats=torch.nn.functional.normalize(torch.rand(b, v, h, w, 4), dim=-1),
        scales=torch.rand(b, v, h, w, 3) + 0.01,
        opacities=torch.rand(b, v, h, w),
        colors=torch.rand(b, v, h, w, 3),
        frame="cam0",
    )


def test_dispatch_returns_own_view_in_grid_order():
    g = _tagged()
    grids = dispatch(g)
    assert grids.shape == (2, 3, len(GRID_CHANNEL_NAMES), 4, 5)
    for i in range(3):
        own = g.view_grid(i)
        assert torch.equal(grids[:, i, 0:3], own.means.permute(0, 3, 1, 2))
        assert torch.equal(grids[:, i, 3], own.opacities)
        assert torch.allclose(grids[:, i, 4:7], own.scales.log().permute(0, 3, 1, 2))
        assert torch.equal(grids[:, i, 7:11], own.quats.permute(0, 3, 1, 2))
        assert torch.equal(grids[:, i, 11:14], own.colors.permute(0, 3, 1, 2))
        assert (grids[:, i, 0] == i + 10 * torch.arange(2).view(2, 1, 1)).all()  # view tag
        assert torch.equal(grids[0, i, 1], torch.arange(4).float().view(4, 1).expand(4, 5))  # row order
        assert torch.equal(grids[0, i, 2], torch.arange(5).float().view(1, 5).expand(4, 5))  # column order


def test_gaussian_grid_matches_dispatch():
    g = _tagged()
    assert torch.equal(gaussian_grid(g.view_grid(1)), dispatch(g)[:, 1])


def test_reconstruct_grids_real_module_and_unify():
    cfg = make_policy_config("gaudp", "tiny", 2)
    batch = make_batch(cfg, 2)
    recon = ConvReconstructor()
    imgs, K = batch[OBS_RGB][:, 0], batch[OBS_K][:, 0]
    grids = reconstruct_grids(recon, imgs, K, cfg.image_size)
    with torch.no_grad():
        direct = dispatch(recon(imgs, K))
    assert torch.equal(grids, direct)
    pose = batch[OBS_WORLD_FROM_CAM][:, 0, 0]
    world = reconstruct_grids(recon, imgs, K, cfg.image_size, world_from_cam0=pose)
    means_cam = direct[:, :, 0:3].permute(0, 1, 3, 4, 2)
    means_world = (
        torch.einsum("bij,bvhwj->bvhwi", pose[:, :3, :3], means_cam) + pose[:, None, None, None, :3, 3]
    )
    assert torch.allclose(world[:, :, 0:3].permute(0, 1, 3, 4, 2), means_world, atol=1e-5)


def test_reconstruct_grids_resizes_to_recon_input():
    class Sized(ConvReconstructor):
        input_size = (16, 20)

    cfg = make_policy_config("gaudp", "tiny", 2)
    batch = make_batch(cfg, 1)
    grids = reconstruct_grids(Sized(), batch[OBS_RGB][:, 0], batch[OBS_K][:, 0], cfg.image_size)
    assert grids.shape == (1, 2, 14, *cfg.image_size)
