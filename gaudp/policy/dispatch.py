"""GauDP's global-context dispatch: a frozen reconstructor turns all agents' views into pixel-aligned
Gaussians, and agent i gets back the H x W grid that came from its own view, laid out as channels.

The reconstructor works in view 0's camera frame. In the "agent" frame (GauDP) agent i's means and
rotations are moved into its own camera frame with the inverse of the reconstructor's own estimate of
cam0_from_cam_i (meta["cam0_from_cam"]), so each cell sits on its own pixel ray; in the "cam0" frame
(the "w/ unify coor." ablation) every grid stays in view 0's frame. Scales, opacities and colours do
not depend on the frame.

Channel layout (GAUSSIAN_CHANNELS = 14, in this order): means xyz (3), opacity (1), log scales (3),
quaternion wxyz (4), colour rgb (3). Log scales because std-devs span orders of magnitude.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
import torch.nn.functional as F

from gaudp.errors import BadInputError
from gaudp.types import Gaussians
from gaudp.variants import DISPATCH_FRAMES

GRID_CHANNEL_NAMES = (
    "mean_x",
    "mean_y",
    "mean_z",
    "opacity",
    "log_scale_x",
    "log_scale_y",
    "log_scale_z",
    "quat_w",
    "quat_x",
    "quat_y",
    "quat_z",
    "color_r",
    "color_g",
    "color_b",
)


@runtime_checkable
class Reconstructor(Protocol):
    """What GauDP needs from gaudp.recon: images (B, V, 3, H, W) in [0, 1] and K (B, V, 3, 3) at that size ->
    pixel-aligned Gaussians (B, V, H', W') in view 0's camera frame. An optional `input_size` (H', W')
    attribute (or `cfg.image_height/width`) says which size the model must be fed."""

    def __call__(self, images: torch.Tensor, K: torch.Tensor) -> Gaussians: ...


def reconstructor_input_size(recon) -> tuple[int, int] | None:
    size = getattr(recon, "input_size", None)
    if size is not None:
        return (int(size[0]), int(size[1]))
    cfg = getattr(recon, "cfg", None)
    if cfg is not None and hasattr(cfg, "image_height") and hasattr(cfg, "image_width"):
        return (int(cfg.image_height), int(cfg.image_width))
    return None


def gaussian_grid(g: Gaussians) -> torch.Tensor:
    """Gaussians with leading dims (B, H, W) -> channel grid (B, 14, H, W)."""
    if len(g.batch_shape) != 3:
        raise BadInputError(
            f"gaussian_grid: expected Gaussians with leading dims (B, H, W), got {tuple(g.batch_shape)}"
        )
    parts = [g.means, g.opacities[..., None], g.scales.clamp_min(1e-8).log(), g.quats, g.colors]
    return torch.cat(parts, dim=-1).permute(0, 3, 1, 2)


def cam_from_cam0(g: Gaussians, view: int) -> torch.Tensor:
    """(B, 4, 4) rigid transform from view 0's frame into view `view`'s, from the reconstructor's pose
    estimate; view 0 is the identity. A reconstructor without a pose estimate cannot dispatch by agent."""
    poses = g.meta.get("cam0_from_cam")
    if poses is None or not g.meta.get("poses_estimated", True):
        raise BadInputError(
            "agent-frame dispatch needs the reconstructor's estimate of each view's pose relative to view 0 "
            "(Gaussians.meta['cam0_from_cam']); this reconstructor provides none"
        )
    T = poses[:, view].to(g.means.dtype)
    R, t = T[..., :3, :3], T[..., :3, 3]
    inv = torch.zeros_like(T)
    inv[..., :3, :3] = R.transpose(-1, -2)
    inv[..., :3, 3] = -(R.transpose(-1, -2) @ t[..., None])[..., 0]
    inv[..., 3, 3] = 1.0
    return inv


def agent_grid_gaussians(g: Gaussians, view: int, frame: str = "agent") -> Gaussians:
    """Pixel-aligned (B, V, H, W) Gaussians -> view `view`'s own (B, H, W) Gaussians in the dispatch frame."""
    if frame not in DISPATCH_FRAMES:
        raise BadInputError(f"dispatch frame {frame!r}: expected one of {', '.join(DISPATCH_FRAMES)}")
    gv = g.view_grid(view)
    if frame == "agent" and view > 0:
        gv = gv.transform(cam_from_cam0(g, view), frame=f"cam{view}")
    return gv


def dispatch(g: Gaussians, frame: str = "agent") -> torch.Tensor:
    """Pixel-aligned (B, V, H, W) Gaussians -> per-agent grids (B, V, 14, H, W); [:, i] is view i's own,
    in agent i's camera frame ("agent", GauDP) or all in view 0's ("cam0", the unify-coords ablation)."""
    if len(g.batch_shape) != 4:
        raise BadInputError(
            f"dispatch: expected pixel-aligned Gaussians (B, V, H, W), got {tuple(g.batch_shape)}"
        )
    views = range(g.batch_shape[1])
    return torch.stack([gaussian_grid(agent_grid_gaussians(g, v, frame)) for v in views], dim=1)


def resize_for_recon(recon, images: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """images (N, V, 3, H, W), K (N, V, 3, 3) -> both at the reconstructor's declared input size."""
    n, v, _, h, w = images.shape
    size = reconstructor_input_size(recon)
    if size is None or size == (h, w):
        return images, K
    sy, sx = size[0] / h, size[1] / w
    images = F.interpolate(
        images.flatten(0, 1), size=size, mode="bilinear", antialias=True, align_corners=False
    )
    images = images.clamp(0, 1).unflatten(0, (n, v))
    scale = torch.tensor([[sx, 0, 0], [0, sy, 0], [0, 0, 1]], dtype=K.dtype, device=K.device)
    return images, scale @ K


def grids_to_size(grids: torch.Tensor, out_size: tuple[int, int]) -> torch.Tensor:
    """(N, V, C, h, w) -> (N, V, C, *out_size), nearest sampling so each cell stays one Gaussian."""
    if grids.shape[-2:] != tuple(out_size):
        grids = F.interpolate(grids.flatten(0, 1), size=out_size, mode="nearest").unflatten(
            0, grids.shape[:2]
        )
    return torch.nan_to_num(grids)


@torch.no_grad()
def reconstruct_grids(
    recon, images: torch.Tensor, K: torch.Tensor, out_size: tuple[int, int], frame: str = "agent"
) -> torch.Tensor:
    """images (N, V, 3, H, W), K (N, V, 3, 3) -> dispatched grids (N, V, 14, *out_size) in `frame`.

    Images are resized (and K rescaled) to the reconstructor's input size when it declares one; the
    grids are resized back with nearest sampling so each cell stays one Gaussian.
    """
    images, K = resize_for_recon(recon, images, K)
    return grids_to_size(dispatch(recon(images, K), frame), out_size)
