"""GauDP's global-context dispatch: a frozen reconstructor turns all agents' views into pixel-aligned
Gaussians, and agent i gets back the H x W grid that came from its own view, laid out as channels.

Channel layout (GAUSSIAN_CHANNELS = 14, in this order): means xyz (3), opacity (1), log scales (3),
quaternion wxyz (4), colour rgb (3). Log scales because std-devs span orders of magnitude.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
import torch.nn.functional as F

from gaudp.errors import BadInputError
from gaudp.types import Gaussians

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


def dispatch(g: Gaussians) -> torch.Tensor:
    """Pixel-aligned (B, V, H, W) Gaussians -> per-agent grids (B, V, 14, H, W); [:, i] is view i's own."""
    if len(g.batch_shape) != 4:
        raise BadInputError(
            f"dispatch: expected pixel-aligned Gaussians (B, V, H, W), got {tuple(g.batch_shape)}"
        )
    return torch.stack([gaussian_grid(g.view_grid(v)) for v in range(g.batch_shape[1])], dim=1)


@torch.no_grad()
def reconstruct_grids(
    recon,
    images: torch.Tensor,
    K: torch.Tensor,
    out_size: tuple[int, int],
    world_from_cam0: torch.Tensor | None = None,
) -> torch.Tensor:
    """images (N, V, 3, H, W), K (N, V, 3, 3) -> dispatched grids (N, V, 14, *out_size).

    Images are resized (and K rescaled) to the reconstructor's input size when it declares one; the
    grids are resized back with nearest sampling so each cell stays one Gaussian. With world_from_cam0
    (N, 4, 4) the Gaussians are first moved from view 0's camera frame into the world (unify_coords).
    """
    n, v, _, h, w = images.shape
    size = reconstructor_input_size(recon)
    if size is not None and size != (h, w):
        sy, sx = size[0] / h, size[1] / w
        images = F.interpolate(
            images.flatten(0, 1), size=size, mode="bilinear", antialias=True, align_corners=False
        )
        images = images.clamp(0, 1).unflatten(0, (n, v))
        scale = torch.tensor([[sx, 0, 0], [0, sy, 0], [0, 0, 1]], dtype=K.dtype, device=K.device)
        K = scale @ K
    g = recon(images, K)
    if world_from_cam0 is not None:
        g = g.transform(world_from_cam0, frame="world")
    grids = dispatch(g)
    if grids.shape[-2:] != tuple(out_size):
        grids = F.interpolate(grids.flatten(0, 1), size=out_size, mode="nearest").unflatten(0, (n, v))
    return torch.nan_to_num(grids)
