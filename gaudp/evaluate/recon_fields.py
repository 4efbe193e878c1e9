"""Put what GauDP sees into an EpisodeRecord: reconstructed Gaussians per checkpoint, dispatched grids, recon panel.

A rollout (expert or policy) records what the cameras saw; this adds, every k-th step, the pixel-aligned
field each reconstructor makes from the agent views alone (RGB + intrinsics, pose-free), so the viewer can
toggle pretrained / finetuned, show each agent's dispatched grid, and compare both models on one
reference step the way `gaudp.recon.compare` does (render at the reference views and the novel global
camera with ground-truth relative poses; PSNR / SSIM, LPIPS only where its weights are on disk).

Writes into the record (in gaudp.types' layout, the keys the viewer reads):
  step.info["gaussians_by_model"] = {name: Gaussians.to_numpy() with leading (V, H, W)}, frame cam0
  step.gaussians_frame_world_from = world_from_cam of agent view 0
  step.dispatched["agent{i}/<colour|depth|opacity|scale|position>"] from the dispatch model
  record.meta["recon"] = {metrics: {name: {psnr, ssim, lpips, ...}}, inputs, gt, renders: {name: {cam: img}}, ...}
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaudp.errors import BadInputError, MismatchError
from gaudp.types import EpisodeRecord

GRID_CHANNELS = ("colour", "depth", "opacity", "scale", "position")


def load_models(paths: Mapping[str, str | Path], device: str = "auto") -> dict[str, Any]:
    """{name: reconstructor checkpoint} -> {name: ReconModel} on `device`, in eval mode."""
    from gaudp.recon.checkpoint import load_checkpoint
    from gaudp.training import resolve_device

    dev = resolve_device(device)
    out = {}
    for name, p in paths.items():
        if not Path(p).exists():
            raise BadInputError(f"{name}: no reconstructor checkpoint at {str(p)!r}", field="recon")
        out[name] = load_checkpoint(p, device=dev).model.eval()
    return out


def agent_camera_names(record: EpisodeRecord) -> list[str]:
    """The agent views in agent order (view 0 = agent 0): record.meta["agent_cameras"], else by name."""
    names = list(record.meta.get("agent_cameras") or [])
    A = len(record.agent_names)
    if not names:
        names = [f"head_camera_agent{i}" for i in range(A)]
    missing = [c for c in names if c not in record.cameras]
    if missing or len(names) != A:
        raise BadInputError(
            f"record: expected {A} agent cameras, found {names} (missing {missing}) among "
            f"{list(record.cameras)}"
        )
    return names


def _model_size(models: Mapping[str, Any]) -> tuple[int, int]:
    sizes = {name: (m.cfg.image_height, m.cfg.image_width) for name, m in models.items()}
    if len(set(sizes.values())) != 1:
        raise MismatchError(f"reconstructors take different image sizes {sizes}; compare models of one size")
    return next(iter(sizes.values()))


def _views(record: EpisodeRecord, i: int, cams: list[str], size: tuple[int, int]):
    """Step i's cameras at the model's size -> rgb (R, h, w, 3) uint8, depth (R, h, w), K (R, 3, 3), as training."""
    from gaudp.recon.data import resize_views

    s = record.steps[i]
    rgb = np.stack([s.rgb[c] for c in cams])
    depth = np.stack(
        [
            np.asarray(s.depth[c], np.float32) if c in s.depth else np.zeros(rgb.shape[1:3], np.float32)
            for c in cams
        ]
    )
    K = np.stack([np.asarray(record.cameras[c].K, np.float32) for c in cams])
    return resize_views(rgb, depth, K, *size)


def _reconstruct(model, rgb: np.ndarray, K: np.ndarray):
    """rgb (V, h, w, 3) uint8, K (V, 3, 3) -> Gaussians (1, V, h, w) in cam0."""
    from gaudp.recon import reconstruct

    dev = next(model.parameters()).device
    images = torch.from_numpy(rgb).permute(0, 3, 1, 2).float().div(255.0)[None].to(dev)
    return reconstruct(model, images, torch.from_numpy(K)[None].to(dev))


def _field(g, dtype) -> dict[str, np.ndarray]:
    """Gaussians (1, V, H, W) -> numpy dict with leading (V, H, W) (views.view_ids reads the layout)."""
    return {k: np.ascontiguousarray(v[0], dtype=dtype) for k, v in g.to_numpy().items()}


def _grids(g, dtype) -> dict[str, np.ndarray]:
    """Dispatch (gaudp.policy.dispatch): agent i gets view i's grid; split into the viewer's channels."""
    from gaudp.policy.dispatch import dispatch

    grids = torch.nan_to_num(dispatch(g))[0].permute(0, 2, 3, 1).float().cpu().numpy()  # (V, H, W, 14)
    out = {}
    for a in range(grids.shape[0]):
        c = grids[a]
        parts = {
            "colour": np.clip(c[..., 11:14], 0, 1),
            "depth": c[..., 2],
            "opacity": c[..., 3],
            "scale": np.exp(c[..., 4:7]),
            "position": c[..., 0:3],
        }
        out.update({f"agent{a}/{k}": np.ascontiguousarray(v, dtype=dtype) for k, v in parts.items()})
    return out


def add_reconstructions(
    record: EpisodeRecord,
    models: Mapping[str, Any],
    *,
    every: int = 4,
    dispatch_model: str | None = None,
    reference_step: int | None = None,
    novel_camera: str | None = None,
    dtype=np.float16,
) -> EpisodeRecord:
    """Fill `record` in place (and return it) with the fields of `models` ({name: ReconModel}).

    Every `every`-th step (and the reference step) gets each model's field from the agent views; grids come
    from `dispatch_model` (default "finetuned" if given, else the last model). Fields the rollout itself
    stored (a GauDP policy's own reconstruction) are dropped so that every field shown comes from a named
    checkpoint. The recon panel uses `reference_step` (default: the middle step) and the first non-agent
    camera as the novel view. `dtype` float16 halves the file (~0.5 mm at 1 m) and float32 keeps it exact.
    """
    if not models:
        raise BadInputError("add_reconstructions models: pass at least one reconstructor")
    if every < 1:
        raise BadInputError(f"expected >= 1, got {every}", field="every")
    if record.num_steps == 0:
        raise BadInputError("record: it has no steps to reconstruct")
    names = list(models)
    disp = dispatch_model or ("finetuned" if "finetuned" in models else names[-1])
    if disp not in models:
        raise BadInputError(f"dispatch_model: {disp!r} is not one of {names}")
    cams = agent_camera_names(record)
    for name, m in models.items():
        if not m.cfg.min_views <= len(cams) <= m.cfg.max_views:
            raise MismatchError(
                f"reconstructor {name!r} takes {m.cfg.min_views}..{m.cfg.max_views} views, the record "
                f"has {len(cams)} agent cameras"
            )
    size = _model_size(models)
    ref = record.num_steps // 2 if reference_step is None else int(reference_step)
    if not 0 <= ref < record.num_steps:
        raise BadInputError(
            f"expected 0..{record.num_steps - 1}, got {reference_step}", field="reference_step"
        )
    world_from_cam0 = np.asarray(record.cameras[cams[0]].world_from_cam, np.float64)
    chosen = set(range(0, record.num_steps, every)) | {ref}
    for i, s in enumerate(record.steps):
        s.gaussians, s.dispatched = None, None
        s.info.pop("gaussians_model", None)
        s.info.pop("gaussians_by_model", None)
        s.gaussians_frame_world_from = None
        if i not in chosen:
            continue
        missing = [c for c in cams if c not in s.rgb]
        if missing:
            continue  # a record without frames at this step (rollouts with record_frames off)
        rgb, _, K = _views(record, i, cams, size)
        by_model = {}
        for name, m in models.items():
            g = _reconstruct(m, rgb, K)
            by_model[name] = _field(g, dtype)
            if name == disp:
                s.dispatched = _grids(g, dtype)
        s.info["gaussians_by_model"] = by_model
        s.gaussians_frame_world_from = world_from_cam0.copy()
    record.meta["recon"] = recon_panel(record, models, ref, cams, novel_camera)
    record.meta["recon"].update({"every": int(every), "dispatch_model": disp, "dtype": np.dtype(dtype).name})
    return record


def recon_panel(
    record: EpisodeRecord,
    models: Mapping[str, Any],
    step: int,
    cams: list[str] | None = None,
    novel_camera: str | None = None,
) -> dict[str, Any]:
    """Reconstruct from step `step`'s agent views; render each model at those views and at the novel camera.

    Returns {"metrics": {name: {psnr, ssim, lpips, psnr_ref, psnr_novel, ssim_ref, ssim_novel, [depth_*]}},
    "inputs": {cam: img}, "gt": {cam: img}, "renders": {name: {cam: img}}, "reference_step", "reference_views",
    "novel_view", "image_size", "lpips": {available, reason}}; images are (h, w, 3) uint8 at the model's size.
    """
    from gaudp.recon.metrics import Lpips, depth_abs_error, lpips_status, psnr, ssim
    from gaudp.recon.train import render

    cams = cams or agent_camera_names(record)
    size = _model_size(models)
    others = [c for c in record.cameras if c not in cams]
    novel = novel_camera or (others[0] if others else None)
    if novel is not None and novel not in record.cameras:
        raise BadInputError(f"{novel!r} is not one of {list(record.cameras)}", field="novel_camera")
    s = record.steps[step]
    shown = cams + ([novel] if novel is not None and novel in s.rgb else [])
    rgb, depth, K = _views(record, step, shown, size)
    W = np.stack([np.asarray(record.cameras[c].world_from_cam, np.float64) for c in shown])
    cam0_from_cam = torch.from_numpy((np.linalg.inv(W[0])[None] @ W).astype(np.float32))[None]
    gt = torch.from_numpy(rgb).permute(0, 3, 1, 2).float().div(255.0)[None]  # (1, R, 3, h, w)
    gt_depth = torch.from_numpy(np.asarray(depth, np.float32))[None]
    status = lpips_status()
    lp = Lpips("cpu") if status.available else None
    nref = len(cams)
    metrics, renders = {}, {}
    for name, m in models.items():
        dev = next(m.parameters()).device
        g = _reconstruct(m, rgb[:nref], K[:nref])
        with torch.inference_mode():
            out = render(g, torch.from_numpy(K)[None].to(dev), cam0_from_cam.to(dev), m.cfg)
        pred = out.rgb.clamp(0, 1).permute(0, 1, 4, 2, 3).float().cpu()  # (1, R, 3, h, w)
        p, q = psnr(pred, gt)[0], ssim(pred, gt)[0]
        row: dict[str, Any] = {
            "psnr": _mean(p),
            "ssim": _mean(q),
            "psnr_ref": _mean(p[:nref]),
            "ssim_ref": _mean(q[:nref]),
        }
        if len(shown) > nref:
            row.update(psnr_novel=float(p[-1]), ssim_novel=float(q[-1]))
        row["lpips"] = _mean(lp(pred[0], gt[0])) if lp is not None else None
        if (gt_depth > 0).any():
            d, a = out.depth[0].float().cpu(), out.alpha[0].float().cpu() > 0.5
            row["depth_ref"] = depth_abs_error(d[:nref], gt_depth[0, :nref], a[:nref])
            if len(shown) > nref:
                row["depth_novel"] = depth_abs_error(d[-1], gt_depth[0, -1], a[-1])
        row["per_view"] = {c: {"psnr": float(p[j]), "ssim": float(q[j])} for j, c in enumerate(shown)}
        metrics[name] = row
        imgs = (pred[0].permute(0, 2, 3, 1).numpy() * 255).round().astype(np.uint8)
        renders[name] = {c: imgs[j] for j, c in enumerate(shown)}
    return {
        "metrics": metrics,
        "inputs": {c: rgb[j] for j, c in enumerate(cams)},
        "gt": {c: rgb[j] for j, c in enumerate(shown)},
        "renders": renders,
        "reference_step": int(s.step),
        "reference_views": list(cams),
        "novel_view": novel if len(shown) > nref else None,
        "image_size": [int(size[0]), int(size[1])],
        "lpips": {"available": lp is not None, "reason": status.reason},
    }


def _mean(t: torch.Tensor) -> float:
    """Mean over finite values (a perfect render gives inf PSNR, which would swamp the mean)."""
    t = t.double()
    finite = t[torch.isfinite(t)]
    return float(finite.mean()) if finite.numel() else float("nan")
