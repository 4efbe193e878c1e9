"""A "ground-truth" Gaussian field from rendered depth: one Gaussian per pixel, coloured by the RGB.

Used to exercise the viewer and the .rrd writer with real geometry before (or beside) the learned
reconstructor; it has the same pixel-aligned layout as the reconstructor's output, (V, H, W, ...).
"""

from __future__ import annotations

import numpy as np

from gaudp.errors import BadInputError
from gaudp.types import Camera


def _rotmat_to_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def gaussians_from_depth(
    rgb: np.ndarray,
    depth: np.ndarray,
    camera: Camera,
    stride: int = 1,
    frame: str = "world",
    world_from_frame: np.ndarray | None = None,
    opacity: float = 0.9,
) -> dict[str, np.ndarray]:
    """Back-project every `stride`-th pixel. rgb (H, W, 3) uint8, depth (H, W) metres (0 = no hit).

    Returns a Gaussians.to_numpy()-style dict with pixel-aligned leading dims (H/stride, W/stride).
    frame "world" puts means in world coordinates; frame "cam" in this camera's frame; any other frame
    needs `world_from_frame` (4, 4). Scales cover a pixel's footprint (std-dev = half a pixel at that
    depth, times stride) so the splats tile the surface without holes.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or depth.shape != rgb.shape[:2]:
        raise BadInputError(
            f"gaussians_from_depth: rgb (H, W, 3) and depth (H, W) expected, got "
            f"{rgb.shape} and {depth.shape}"
        )
    if stride < 1:
        raise BadInputError(f"gaussians_from_depth stride: expected >= 1, got {stride}")
    K = np.asarray(camera.K, dtype=np.float64)
    H, W = depth.shape
    ys, xs = np.mgrid[0:H:stride, 0:W:stride]
    z = np.asarray(depth, dtype=np.float64)[ys, xs]
    valid = np.isfinite(z) & (z > 0)
    z = np.where(valid, z, 1.0)
    u, v = xs + 0.5, ys + 0.5
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    world_from_cam = np.asarray(camera.world_from_cam, dtype=np.float64)
    if frame == "cam":
        target_from_cam = np.eye(4)
    elif frame == "world":
        target_from_cam = world_from_cam
    else:
        if world_from_frame is None:
            raise BadInputError(f"gaussians_from_depth frame={frame!r}: pass world_from_frame (4, 4)")
        target_from_cam = np.linalg.inv(np.asarray(world_from_frame, dtype=np.float64)) @ world_from_cam
    R, t = target_from_cam[:3, :3], target_from_cam[:3, 3]
    means = pc @ R.T + t
    sigma = 0.5 * stride * z / K[0, 0]
    scales = np.stack([sigma, sigma, sigma * 0.5], -1)
    quat = _rotmat_to_wxyz(R)
    colors = rgb[ys, xs].astype(np.float32) / 255.0
    return {
        "means": means.astype(np.float32),
        "quats": np.broadcast_to(quat, (*z.shape, 4)).astype(np.float32),
        "scales": scales.astype(np.float32),
        "opacities": np.where(valid, opacity, 0.0).astype(np.float32),
        "colors": colors,
    }


def stack_views(fields: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per-view grids (H, W, ...) -> one pixel-aligned field (V, H, W, ...) as the reconstructor emits."""
    return {k: np.stack([f[k] for f in fields]) for k in fields[0]}
