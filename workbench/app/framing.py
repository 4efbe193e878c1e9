"""Where a new browser's 3-D view starts: the workspace framed, its Gaussians in sight, left of the controls.

The control panel floats over the right of the canvas (about 380 px of a 1600 px page), so a view centred
on the workspace puts a third of it under the panel. The opening camera looks from the global camera's side
of the table, turned 35 degrees about the vertical so no task camera's frustum sits between it and the
field, and is placed as close as it can be while the box around the first field's Gaussians (or the
workspace box when the record has none) fits in the page's part left of the panel.
"""

from __future__ import annotations

import numpy as np

from gaudp.types import EpisodeRecord
from workbench.app import views

FOV_Y = np.radians(75.0)  # viser's default vertical field of view
PAGE = (1600, 1000)  # the window the opening view is fitted to (px)
PANEL_PX = 380  # width the control panel covers at the right
TURN = np.radians(35.0)  # about the vertical, away from the global camera's own line of sight
ELEVATION = np.arctan2(1.0, 1.5)  # looking down about 34 degrees


def field_box(record: EpisodeRecord, opacity_min: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) world box holding 90 % of the first field's Gaussians inside the workspace crop."""
    lo, hi = (np.asarray(b, np.float64) for b in views.WORKSPACE_BOUNDS)
    for s in record.steps:
        models = views.models_at(s)
        if not models:
            continue
        g = models.get(views.DEFAULT_MODEL) or next(iter(models.values()))
        centres = views.splat_arrays(
            g, s.gaussians_frame_world_from, opacity_min, crop=views.WORKSPACE_BOUNDS
        )[0]
        if len(centres) >= 20:
            lo, hi = np.percentile(centres, 5, axis=0), np.percentile(centres, 95, axis=0)
        break
    return lo, hi


def _ndc(points: np.ndarray, eye: np.ndarray, target: np.ndarray, aspect: float) -> np.ndarray:
    """Normalised device coordinates (N, 2) in [-1, 1] of world points seen from eye looking at target, +z up."""
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    v = points - eye
    z = np.maximum(v @ f, 1e-6)
    ty = np.tan(FOV_Y / 2)
    return np.stack([(v @ r) / (z * ty * aspect), (v @ u) / (z * ty)], -1)


def opening_view(
    record: EpisodeRecord, look_at=None, page: tuple[int, int] = PAGE, panel_px: int = PANEL_PX
) -> tuple[np.ndarray, np.ndarray] | None:
    """(eye, target) of the opening view, or None for a record without cameras."""
    cams = record.cameras
    name = next((n for n in cams if "global" in n), next(iter(cams), None))
    if name is None:
        return None
    lo, hi = (np.asarray(b, np.float64) for b in field_box(record))
    centre = np.asarray(look_at, np.float64) if look_at is not None else (lo + hi) / 2
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    side = np.asarray(cams[name].world_from_cam, np.float64)[:3, 3] - centre
    yaw = np.arctan2(side[1], side[0]) + TURN
    d = np.array([np.cos(yaw) * np.cos(ELEVATION), np.sin(yaw) * np.cos(ELEVATION), np.sin(ELEVATION)])
    aspect = page[0] / page[1]
    right_edge = 1.0 - 2.0 * panel_px / page[0]  # the panel's left edge in NDC
    want = ((-1.0 + right_edge) / 2, 0.0)  # the middle of what the panel leaves free (NDC)
    r = np.cross(-d, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    half_width = np.tan(FOV_Y / 2) * aspect  # the view's half width per metre of distance
    for dist in np.linspace(0.6, 8.0, 149):
        if ((corners - (centre + dist * d)) @ -d).min() < 0.2:  # a corner behind or at the camera
            continue
        target = centre.copy()
        for _ in range(3):  # slide sideways so the box sits in the middle of the free part
            ndc = _ndc(corners, target + dist * d, target, aspect)
            target = target + r * ((ndc[:, 0].min() + ndc[:, 0].max()) / 2 - want[0]) * dist * half_width
        eye = target + dist * d
        ndc = _ndc(corners, eye, target, aspect)
        if (
            ndc[:, 0].min() >= -0.97
            and ndc[:, 0].max() <= right_edge - 0.03
            and np.abs(ndc[:, 1]).max() <= 0.9
        ):
            return eye, target
    return centre + 8.0 * d, centre
