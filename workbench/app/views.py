"""Pure functions from an EpisodeRecord step to what the app shows (arrays and images, no viser).

Kept apart from the server so they can be tested and timed alone, and reused by the .rrd writer.
"""

from __future__ import annotations

import numpy as np

from gaudp.types import Camera, EpisodeRecord, StepRecord, quat_to_rotmat

# One colour per agent (dispatch colouring, chunk overlays), RGB uint8.
AGENT_COLORS = np.array(
    [[230, 60, 50], [40, 120, 230], [60, 180, 75], [240, 170, 30], [150, 80, 200], [70, 200, 200]],
    dtype=np.uint8,
)
DEFAULT_MODEL = "finetuned"


def agent_color(i: int) -> np.ndarray:
    return AGENT_COLORS[i % len(AGENT_COLORS)]


# ---------------------------------------------------------------------------------------------- Gaussians


def models_at(step: StepRecord) -> dict[str, dict[str, np.ndarray]]:
    """Gaussian fields at a step keyed by model name.

    `info["gaussians_by_model"]` = {"pretrained": {...}, "finetuned": {...}} when a rollout stored both;
    otherwise `step.gaussians` under the name in info["gaussians_model"] (default "finetuned").
    """
    by_model = step.info.get("gaussians_by_model") if step.info else None
    if by_model:
        return dict(by_model)
    if step.gaussians is not None:
        return {str(step.info.get("gaussians_model", DEFAULT_MODEL)): step.gaussians}
    return {}


def gaussian_steps(record: EpisodeRecord) -> np.ndarray:
    """For every step, the index of the latest step at or before it that holds Gaussians (-1 if none).

    Reconstruction runs only at policy calls, so the view holds the last field between calls.
    """
    out = np.full(record.num_steps, -1, dtype=np.int64)
    last = -1
    for i, s in enumerate(record.steps):
        if models_at(s):
            last = i
        out[i] = last
    return out


def all_model_names(record: EpisodeRecord) -> list[str]:
    names: list[str] = []
    for s in record.steps:
        for n in models_at(s):
            if n not in names:
                names.append(n)
    return names


def view_ids(g: dict[str, np.ndarray], info: dict | None = None) -> np.ndarray | None:
    """(N,) source view of each Gaussian: from a pixel-aligned (V, H, W) or (1, V, H, W) layout, or
    from info["gaussians_view"] when the field was stored flat. None when unknown."""
    lead = g["means"].shape[:-1]
    if len(lead) == 4:
        lead = lead[1:]
    if len(lead) == 3:
        return np.repeat(np.arange(lead[0]), lead[1] * lead[2])
    if info and info.get("gaussians_view") is not None:
        return np.asarray(info["gaussians_view"]).reshape(-1)
    return None


def rotmats_np(quats: np.ndarray) -> np.ndarray:
    """wxyz (N, 4) -> rotation matrices (N, 3, 3), normalising first (gaudp.types.quat_to_rotmat on numpy)."""
    import torch

    return quat_to_rotmat(torch.from_numpy(np.ascontiguousarray(quats))).numpy().reshape(-1, 3, 3)


_TRIU = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_FULL_FROM_TRIU = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])


def _covariance_triu(R: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """(N, 6) upper triangle of R diag(s^2) R^T, entry by entry (far faster than batched 3x3 matmuls)."""
    s2 = scales * scales
    return np.stack([(R[:, i, :] * R[:, j, :] * s2).sum(-1) for i, j in _TRIU], -1)


def covariances_np(quats: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """wxyz (N, 4), std-dev (N, 3) -> (N, 3, 3) covariance R S S^T R^T (float32, vectorised)."""
    tri = _covariance_triu(rotmats_np(quats.astype(np.float32)), scales.astype(np.float32))
    return tri[:, _FULL_FROM_TRIU].reshape(-1, 3, 3)


def _to_half(a: np.ndarray) -> np.ndarray:
    """float32 -> float16; through torch when it is already loaded (numpy's cast is ~4x slower, ~3 ms per
    50k covariances), never importing torch for it: that alone would delay the first frame by seconds."""
    import sys

    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)).half().numpy()
        except AttributeError:  # another thread is still importing torch (a replay, a rollout): not ready yet
            pass
    return np.ascontiguousarray(a, dtype=np.float16)


# World-frame box (metres) the "crop to workspace" view keeps: DP3's workspace crop (gaudp.policy.config.
# PointCloudConfig), with the table top (z = 0) kept. Pixels of the floor and of the empty background
# become Gaussians metres away (81 % of the shipped sample's field), which hide the table from most angles.
WORKSPACE_BOUNDS = ((-0.8, -1.0, -0.05), (0.8, 1.0, 0.8))


def splat_arrays(
    g: dict[str, np.ndarray],
    world_from_frame: np.ndarray | None = None,
    opacity_min: float = 0.0,
    color_by: str = "rgb",
    views: np.ndarray | None = None,
    max_gaussians: int | None = None,
    crop: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One step's field -> viser's (centers (N,3), covariances (N,3,3) float16, rgbs (N,3), opacities (N,1)), world.

    color_by "view" paints each Gaussian with its source view's agent colour (which agent it is
    dispatched to); `max_gaussians` keeps an even stride subset (bandwidth on slow clients), each widened
    by sqrt(N / max) so the subset still covers the surfaces. `crop` (lo, hi) keeps only the Gaussians
    whose world-frame centre lies inside that box.
    """
    means = g["means"].reshape(-1, 3).astype(np.float32)
    quats = g["quats"].reshape(-1, 4).astype(np.float32)
    scales = g["scales"].reshape(-1, 3).astype(np.float32)
    opac = g["opacities"].reshape(-1).astype(np.float32)
    cols = g["colors"].reshape(-1, 3).astype(np.float32)
    keep = opac > opacity_min
    T = None if world_from_frame is None else np.asarray(world_from_frame, dtype=np.float32)
    if crop is not None:
        world = means if T is None else means @ T[:3, :3].T + T[:3, 3]
        lo, hi = np.asarray(crop[0], np.float32), np.asarray(crop[1], np.float32)
        keep &= ((world >= lo) & (world <= hi)).all(axis=1)
    if views is not None and len(views) == len(opac) and color_by == "view":
        cols = AGENT_COLORS[views % len(AGENT_COLORS)].astype(np.float32) / 255.0
    grow = 1.0
    if max_gaussians is not None and keep.sum() > max_gaussians:
        idx = np.flatnonzero(keep)
        grow = len(idx) / max_gaussians
        keep = np.zeros_like(keep)
        keep[idx[np.linspace(0, len(idx) - 1, max_gaussians).astype(np.int64)]] = True
    means, quats, scales, opac, cols = means[keep], quats[keep], scales[keep], opac[keep], cols[keep]
    R = rotmats_np(quats)
    if T is not None:
        means = means @ T[:3, :3].T + T[:3, 3]
        if not np.allclose(T[:3, :3], np.eye(3)):  # one (3N, 3) BLAS product, not N batched 3x3 ones
            R = (R.transpose(0, 2, 1).reshape(-1, 3) @ T[:3, :3].T).reshape(-1, 3, 3).transpose(0, 2, 1)
    # a subset of a surface-tiling field leaves holes: widen each kept Gaussian to cover its share of area
    tri = _covariance_triu(R, scales * np.float32(np.sqrt(grow)))
    # viser sends covariances as float16 anyway; converting here keeps it off viser's slow numpy cast
    covs = _to_half(tri)[:, _FULL_FROM_TRIU].reshape(-1, 3, 3)
    return means, covs, np.clip(cols, 0, 1), opac[:, None]


# ------------------------------------------------------------------------------------------ grid images


def colormap(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Scalars (H, W) -> (H, W, 3) uint8 with a fixed range so frames compare across steps (turbo)."""
    import cv2

    v = np.nan_to_num((np.asarray(values, dtype=np.float32) - lo) / max(hi - lo, 1e-9), nan=0.0)
    u8 = (np.clip(v, 0, 1) * 255).astype(np.uint8)
    return cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)[..., ::-1].copy()


def upscale(img: np.ndarray, width: int) -> np.ndarray:
    """Nearest-neighbour resize to `width` (GUI images show at natural size; small grids need blowing up)."""
    import cv2

    h, w = img.shape[:2]
    if w == width:
        return img
    interp = cv2.INTER_NEAREST if width > w else cv2.INTER_AREA
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=interp)


GRID_CHANNELS = ("colour", "depth", "opacity", "scale", "position")
# fixed display ranges: metres for depth, log10 metres for scale, metres for positions
_RANGES = {"depth": (0.0, 2.0), "opacity": (0.0, 1.0), "scale": (-3.5, -1.0), "position": (-1.0, 1.0)}


def grid_channel_image(grid: np.ndarray, channel: str) -> np.ndarray:
    """One dispatched-grid channel (H, W[, C]) -> displayable (H, W, 3) uint8."""
    a = np.asarray(grid, dtype=np.float32)
    if channel in ("colour", "color", "rgb"):
        return (np.clip(a[..., :3], 0, 1) * 255).astype(np.uint8)
    if channel == "position":
        lo, hi = _RANGES["position"]
        return (np.clip((a[..., :3] - lo) / (hi - lo), 0, 1) * 255).astype(np.uint8)
    if channel == "scale":
        s = np.linalg.norm(a, axis=-1) / np.sqrt(3) if a.ndim == 3 else a
        return colormap(np.log10(np.clip(s, 1e-6, None)), *_RANGES["scale"])
    if a.ndim == 3:
        a = a[..., 0]
    return colormap(a, *_RANGES.get(channel, (float(np.nanmin(a)), float(np.nanmax(a)))))


def dispatched_grids(
    step: StepRecord, num_agents: int, model: str | None = None
) -> dict[int, dict[str, np.ndarray]]:
    """Per agent, the grid channels at this step: {agent: {channel: (H, W[, C])}}.

    Uses `step.dispatched` ("agent{i}/<channel>"), which a GauDP rollout and add_reconstructions store in
    each agent's own dispatch frame. A record with only a pixel-aligned field falls back to view i's grid of
    that field, positions and depth left in the field's frame (view 0's), so expert replays show it too.
    """
    out: dict[int, dict[str, np.ndarray]] = {}
    if step.dispatched:
        for key, arr in step.dispatched.items():
            agent, _, chan = key.partition("/")
            if agent.startswith("agent") and agent[5:].isdigit():
                out.setdefault(int(agent[5:]), {})[chan] = np.asarray(arr)
        if out:
            return out
    models = models_at(step)
    if not models:
        return out
    g = models.get(model) if model in models else next(iter(models.values()))
    lead = g["means"].shape[:-1]
    if len(lead) == 4:
        g = {k: v[0] for k, v in g.items()}
        lead = lead[1:]
    if len(lead) != 3:
        return out
    for a in range(min(num_agents, lead[0])):
        means = g["means"][a]
        out[a] = {
            "colour": g["colors"][a],
            "depth": means[..., 2],
            "opacity": g["opacities"][a],
            "scale": g["scales"][a],
            "position": means,
        }
    return out


# ---------------------------------------------------------------------------------------------- overlays


def project_path(camera: Camera, points: np.ndarray) -> np.ndarray:
    """World points (M, 3) -> pixel coords (M, 2), NaN for points behind the camera."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    uv, z = camera.project(pts)
    uv[~(z > 1e-6) | ~np.isfinite(pts).all(-1)] = np.nan
    return uv


def draw_paths(
    img: np.ndarray, paths: list[np.ndarray], colors: list[np.ndarray], thickness: int = 1, dots: bool = True
) -> np.ndarray:
    """Polylines (M, 2) in pixel coords drawn on a copy of img (H, W, 3) uint8; NaN points break a line."""
    import cv2

    out = np.ascontiguousarray(img.copy())
    for uv, c in zip(paths, colors, strict=True):
        col = tuple(int(x) for x in c)
        good = np.isfinite(uv).all(-1)
        pts = np.round(np.where(good[:, None], uv, 0) * 16).astype(np.int64)
        for i in range(len(uv) - 1):
            if good[i] and good[i + 1]:
                cv2.line(out, tuple(pts[i]), tuple(pts[i + 1]), col, thickness, cv2.LINE_AA, shift=4)
        if dots and good.any():
            cv2.circle(out, tuple(pts[np.flatnonzero(good)[-1]]), 2 * 16, col, -1, cv2.LINE_AA, shift=4)
    return out


def segments(path: np.ndarray) -> np.ndarray:
    """Polyline (M, 3) -> (M-1, 2, 3) segments, dropping ones with NaN ends."""
    p = np.asarray(path, dtype=np.float32)
    if len(p) < 2:
        return np.zeros((0, 2, 3), np.float32)
    seg = np.stack([p[:-1], p[1:]], 1)
    return seg[np.isfinite(seg).all((1, 2))]


def latest_chunk_index(record: EpisodeRecord, t: int) -> int:
    """The latest step at or before t with a predicted chunk (-1 if none)."""
    for i in range(t, -1, -1):
        if record.steps[i].predicted_chunk is not None:
            return i
    return -1


# ---------------------------------------------------------------------------------------------- text


def failure_step(record: EpisodeRecord) -> int | None:
    """The step to look at when a rollout failed: the first flagged with info["failure"], else the last."""
    for i, s in enumerate(record.steps):
        if s.info and s.info.get("failure"):
            return i
    if not record.success and record.num_steps:
        return record.num_steps - 1
    return None


def status_markdown(record: EpisodeRecord, t: int) -> str:
    s = record.steps[t]
    first = record.first_success_step()
    outcome = "**success**" if record.success else "**failure**"
    lat = "n/a" if s.policy_latency_s is None else f"{s.policy_latency_s * 1000:.1f} ms"
    lats = [x.policy_latency_s for x in record.steps if x.policy_latency_s is not None]
    mean_lat = f"{np.mean(lats) * 1000:.1f} ms" if lats else "n/a"
    rows = [
        ("task", record.task),
        ("seed", str(record.seed)),
        ("source", record.source),
        ("outcome", outcome + (f" at step {first}" if first is not None else "")),
        ("step", f"{s.step} / {record.steps[-1].step}"),
        ("success now", "yes" if s.success else "no"),
        ("policy latency", lat),
        ("mean latency", mean_lat),
    ]
    if s.info and s.info.get("failure"):
        rows.append(("failure", str(s.info["failure"])))
    return "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)


def recon_markdown(record: EpisodeRecord) -> str:
    """PSNR/SSIM/LPIPS per model from record.meta["recon"]["metrics"] = {model: {metric: value}}."""
    metrics = (record.meta.get("recon") or {}).get("metrics") or {}
    if not metrics:
        return "_No reconstruction metrics in this record._"
    names = ["psnr", "ssim", "lpips"]
    lines = ["| model | PSNR | SSIM | LPIPS |", "|---|---|---|---|"]
    for model, m in metrics.items():
        vals = [m.get(n) for n in names]
        lines.append(
            f"| {model} | " + " | ".join("n/a" if v is None else f"{float(v):.3f}" for v in vals) + " |"
        )
    return "\n".join(lines)
