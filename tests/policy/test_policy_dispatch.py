"""Dispatch: agent i gets exactly the Gaussians made from view i's pixels, in grid order."""

from __future__ import annotations

import pytest
import torch

from gaudp.errors import BadInputError
from gaudp.policy import dispatch, make_policy_config, reconstruct_grids
from gaudp.policy.dispatch import GRID_CHANNEL_NAMES
from gaudp.types import OBS_K, OBS_RGB, Gaussians
from tests.helpers.policy import make_batch, tiny_reconstructor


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
    grids = dispatch(g, "cam0")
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


def _pixel_error(grids: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """grids (B, V, 14, H, W), K (B, V, 3, 3) -> (B, V, H, W) px distance from each cell's projection with
    view v's own K to the centre of the pixel it came from."""
    b, v, _, h, w = grids.shape
    means = grids[:, :, 0:3].permute(0, 1, 3, 4, 2)
    uvw = torch.einsum("bvij,bvhwj->bvhwi", K, means)
    uv = uvw[..., :2] / uvw[..., 2:].clamp_min(1e-9)
    ys, xs = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
    return (uv - torch.stack([xs, ys], -1)).norm(dim=-1)


def test_agent_frame_cells_reproject_onto_their_own_pixels():
    cfg = make_policy_config("gaudp", "tiny", 3)
    batch = make_batch(cfg, 2)
    imgs, K = batch[OBS_RGB][:, 0], batch[OBS_K][:, 0]
    grids = reconstruct_grids(tiny_reconstructor(), imgs, K, cfg.image_size)  # the default: agent frame
    err = _pixel_error(grids, K)
    for i in range(3):
        assert err[:, i].max() <= 1e-3, (i, err[:, i].max())  # on its own pixel's ray, to float32 rounding


def test_unify_coords_keeps_agent0_and_puts_every_other_agent_in_frame0():
    cfg = make_policy_config("gaudp", "tiny", 3, "unify_coords")
    assert cfg.variant.frame == "cam0"
    batch = make_batch(cfg, 2)
    imgs, K = batch[OBS_RGB][:, 0], batch[OBS_K][:, 0]
    recon = tiny_reconstructor()
    unified = reconstruct_grids(recon, imgs, K, cfg.image_size, cfg.variant.frame)
    agent = reconstruct_grids(recon, imgs, K, cfg.image_size, "agent")
    with torch.no_grad():
        field = recon(imgs, K)  # view 0's frame
    assert torch.equal(unified[:, 0], agent[:, 0])
    poses = field.meta["cam0_from_cam"]  # (B, V, 4, 4): every view its own, so a view mixed up would show
    assert (poses[:, 1] - poses[:, 2]).abs().amax() > 1e-2
    assert (poses[:, 1:, :3, 3] - torch.tensor([0.3, 0.0, 0.05])).norm(dim=-1).amax() < 0.3  # near the bias's
    for i in (1, 2):
        assert torch.allclose(unified[:, i, 0:3].permute(0, 2, 3, 1), field.means[:, i])
        # the same Gaussians in frame i: cam0 = R_i x + t_i with the pose the model reports, shapes and
        # colours untouched
        T = poses[:, i]  # (B, 4, 4)
        x = agent[:, i, 0:3].permute(0, 2, 3, 1)
        moved = torch.einsum("bij,bhwj->bhwi", T[:, :3, :3], x) + T[:, None, None, :3, 3]
        assert torch.allclose(moved, field.means[:, i], atol=1e-5)
        assert torch.equal(unified[:, i, 3:7], agent[:, i, 3:7])
        assert torch.equal(unified[:, i, 11:14], agent[:, i, 11:14])
        assert _pixel_error(unified, K)[:, i].median() > 1.0  # frame 0 is not agent i's own


def test_agent_frame_needs_a_pose_estimate():
    g = _tagged()
    with pytest.raises(BadInputError, match="pose"):
        dispatch(g)  # no meta["cam0_from_cam"]
    assert dispatch(g, "cam0").shape == (2, 3, 14, 4, 5)
    with pytest.raises(BadInputError, match="frame"):
        dispatch(g, "world")


def test_reconstruct_grids_resizes_to_recon_input():
    recon = tiny_reconstructor(image_size=(16, 24))  # fed at its own size, its grids back at the policy's
    cfg = make_policy_config("gaudp", "tiny", 2)
    batch = make_batch(cfg, 1)
    grids = reconstruct_grids(recon, batch[OBS_RGB][:, 0], batch[OBS_K][:, 0], cfg.image_size)
    assert grids.shape == (1, 2, 14, *cfg.image_size)
