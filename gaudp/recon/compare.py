"""Compare two reconstructors (e.g. pretrained vs finetuned) on held-out episodes, as the paper's Table 3.

Each model reconstructs from the reference views (every agent camera, 2 to 4, as the policy's
reconstructor sees them; view 0 = agent 0) and is rendered, at ground-truth relative poses, at three kinds
of view reported apart:
- reference: the input views themselves (the mean over the agents' cameras);
- global: the task's global camera. It is *not* a novel view: it sits at one fixed pose in every episode
  and is a render target at finetuning, so only the episodes are new to the model there;
- novel: a camera no training episode rendered (gaudp.recon.novel_view: the global camera orbited by a
  fixed 30 degrees about the table's vertical axis), rendered by replaying each held-out episode in the
  simulator. Reported unavailable, with the reason, for a store the simulator cannot replay.
Held out means by seed (gaudp.recon.heldout): every store episode whose seed neither model trained on.
Reported: PSNR, SSIM, LPIPS (or "unavailable" with the reason; gaudp.recon.perceptual) and median absolute
depth error in metres (where the render is opaque and the ground truth valid), plus side-by-side images.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaudp.errors import BadInputError, MismatchError
from gaudp.io import atomic_path, atomic_write_json, atomic_write_text
from gaudp.recon import checkpoint as ckpt
from gaudp.recon import novel_view as nv
from gaudp.recon.config import ReconConfig
from gaudp.recon.data import EpisodeBatches, ReconBatch, resize_views
from gaudp.recon.heldout import heldout_by_seed, trained_seeds
from gaudp.recon.metrics import Lpips, depth_abs_error, load_lpips, psnr, ssim, summarize
from gaudp.recon.train import render
from gaudp.training import resolve_device

# 1: "novel" meant the global camera; 2: reference / global / novel reported apart; 3: every agent view
COMPARE_FORMAT = 3
VIEWS = ("ref", "global", "novel")
VIEW_NAMES = {"ref": "reference", "global": "global camera", "novel": "novel camera"}
METRICS = ("psnr", "ssim", "lpips", "depth")


def _with_novel(
    batch: ReconBatch, source: EpisodeBatches, items: list[int], novel: nv.NovelFrames, cfg: ReconConfig
) -> ReconBatch:
    """`batch` with the novel camera appended as its last render view (pose relative to context view 0)."""
    rgbs, depths, Ks, poses = [], [], [], []
    for i in items:
        f = novel.frames[source.index[i]]
        rgb, depth, K = resize_views(
            f["rgb"][None], f["depth"][None], f["K"][None], cfg.image_height, cfg.image_width
        )
        world_from_cam0 = source.frames[i]["world_from_cam"][0].astype(np.float64)
        poses.append(np.linalg.inv(world_from_cam0) @ f["world_from_cam"].astype(np.float64))
        rgbs.append(rgb[0])
        depths.append(depth[0])
        Ks.append(K[0])
    rgb_t = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2)[:, None].float() / 255.0  # (B, 1, 3, H, W)
    depth_t = torch.from_numpy(np.stack(depths))[:, None].float()  # (B, 1, H, W)
    K_t = torch.from_numpy(np.stack(Ks))[:, None].float()  # (B, 1, 3, 3)
    pose_t = torch.from_numpy(np.stack(poses))[:, None].float()  # (B, 1, 4, 4)
    return ReconBatch(
        batch.context_rgb,
        batch.context_K,
        torch.cat([batch.render_rgb, rgb_t], 1),
        torch.cat([batch.render_depth, depth_t], 1),
        torch.cat([batch.render_K, K_t], 1),
        torch.cat([batch.render_cam0_from_cam, pose_t], 1),
        batch.context_cam0_from_cam,
        batch.num_heldout + 1,
    )


def _evaluate(model, batch: ReconBatch, lp: Lpips | None, has_novel: bool):
    """-> per-sample metrics dict, rendered rgb (B, S, H, W, 3), depth (B, S, H, W), alpha, gt, gt depth,
    for the S = V reference views, the global camera and (has_novel) the novel camera, in that order."""
    cfg = model.cfg
    v = batch.num_context  # every agent camera
    sel = list(range(v)) + [v]  # refs + the first non-agent (global) camera
    if has_novel:
        sel.append(batch.render_rgb.shape[1] - 1)
    groups = {"ref": list(range(v)), "global": [v]}
    if has_novel:
        groups["novel"] = [v + 1]
    with torch.inference_mode():
        model.eval()
        g = model(batch.context_rgb, batch.context_K)
        out = render(g, batch.render_K[:, sel], batch.render_cam0_from_cam[:, sel], cfg)
    pred = out.rgb.permute(0, 1, 4, 2, 3).clamp(0, 1)  # (B, S, 3, H, W)
    gt = batch.render_rgb[:, sel]
    gt_depth = batch.render_depth[:, sel]
    p, s = psnr(pred, gt), ssim(pred, gt)  # (B, S)
    lps = lp(pred.flatten(0, 1), gt.flatten(0, 1)).reshape(p.shape) if lp is not None else None
    rows = []
    for b in range(p.shape[0]):
        mask = out.alpha[b] > 0.5
        row = {}
        for view, idx in groups.items():
            row[f"psnr_{view}"] = p[b, idx].mean().item()
            row[f"ssim_{view}"] = s[b, idx].mean().item()
            row[f"depth_{view}"] = depth_abs_error(out.depth[b, idx], gt_depth[b, idx], mask[idx])
            if lps is not None:
                row[f"lpips_{view}"] = lps[b, idx].mean().item()
        rows.append(row)
    return rows, out.rgb.clamp(0, 1), out.depth, out.alpha, gt, gt_depth


def _depth_image(d: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Depth (H, W) metres -> (H, W, 3) uint8, near bright, invalid black."""
    t = np.clip((hi - d) / max(hi - lo, 1e-6), 0, 1)
    img = np.stack([t, t**2, 1 - t], -1) * (d > 0)[..., None]
    return (img * 255).astype(np.uint8)


def _sample_image(gt, gt_depth, ra, da, rb, db) -> np.ndarray:
    """Rows: ref 0 .. ref V-1, global, novel (when rendered). Columns: ground truth (= the input for the refs),
    render A, render B, depth GT, depth A, depth B."""
    rows = []
    valid = gt_depth[gt_depth > 0]
    lo, hi = (float(np.percentile(valid, 2)), float(np.percentile(valid, 90))) if valid.size else (0.0, 1.0)
    for r in range(gt.shape[0]):
        cols = [gt[r].transpose(1, 2, 0), ra[r], rb[r]]
        cols = [(np.clip(c, 0, 1) * 255).astype(np.uint8) for c in cols]
        cols += [_depth_image(gt_depth[r], lo, hi), _depth_image(da[r], lo, hi), _depth_image(db[r], lo, hi)]
        sep = np.full((cols[0].shape[0], 2, 3), 255, np.uint8)
        rows.append(np.concatenate(sum([[c, sep] for c in cols], [])[:-1], 1))
    sep = np.full((2, rows[0].shape[1], 3), 255, np.uint8)
    return np.concatenate(sum([[r, sep] for r in rows], [])[:-1], 0)


def _span(seeds: list[int]) -> str:
    seeds = sorted(seeds)
    return f"{seeds[0]}" if len(seeds) == 1 else f"{seeds[0]}..{seeds[-1]}"


def compare(
    a: str | Path,
    b: str | Path,
    data: str | Path,
    out: str | Path,
    frames_per_episode: int = 4,
    max_episodes: int | None = None,
    device: str = "auto",
    seed: int = 0,
    images: int = 4,
    lpips_weights: str | Path | None = None,
    train_data: str | Path | None = None,
    novel_view: bool = True,
) -> dict[str, Any]:
    """Score checkpoints `a` and `b` on the held-out episodes of the store at `data`; write results to `out`.

    lpips_weights: LPIPS backbone file (else torch hub's cache; else LPIPS is unavailable). train_data: the
    store an old checkpoint's meta names its training episodes by index in, where that has moved.
    novel_view: False skips the simulator replay (the novel camera is then reported as skipped).
    """
    from gaudp.data.store import EpisodeStore

    dev = resolve_device(device)
    la, lb = ckpt.load_checkpoint(a, device=dev), ckpt.load_checkpoint(b, device=dev)
    ca, cb = la.model.cfg, lb.model.cfg
    if (ca.image_height, ca.image_width) != (cb.image_height, cb.image_width):
        raise MismatchError(
            f"compare: --a takes {ca.image_height}x{ca.image_width} images, --b "
            f"{cb.image_height}x{cb.image_width}; compare models of one size"
        )
    store = EpisodeStore.open(data)
    views = len(store.spec.agent_cameras)
    for name, c in (("a", ca), ("b", cb)):
        if not c.min_views <= views <= c.max_views:
            raise MismatchError(
                f"--{name} takes {c.min_views}..{c.max_views} views; the store has {views} agent cameras",
                field="data",
            )
    if len(store.spec.cameras) <= len(store.spec.agent_cameras):
        raise MismatchError("the store has no global (non-agent) camera to render", field="data")
    trained = [trained_seeds(la.meta, "a", a, train_data), trained_seeds(lb.meta, "b", b, train_data)]
    eps = heldout_by_seed(store, trained)
    if not eps:
        seeds = [int(e["seed"]) for e in store.episodes]
        raise BadInputError(
            f"none of its {len(seeds)} episode(s) is held out: every seed "
            f"({_span(seeds) if seeds else 'none'}) is a training seed of a or b; "
            "compare on episodes of other seeds",
            field="data",
        )
    if max_episodes is not None:
        eps = eps[:max_episodes]
    # frames: evenly spaced over each episode, never only the first (static) frames
    lengths = [int(store.episodes[e]["length"]) for e in eps]
    stride = max(1, min(lengths) // max(frames_per_episode, 1))
    source = EpisodeBatches(store, eps, ca, frame_stride=stride)
    rng = np.random.default_rng(seed)
    n = len(source)
    take = sorted(rng.choice(n, size=min(n, frames_per_episode * len(eps)), replace=False).tolist())
    reason = nv.unavailable_reason(store) if novel_view else "skipped (novel_view off)"
    novel = None
    if reason is None:
        wanted: dict[int, list[int]] = {}
        for i in take:
            e, t = source.index[i]
            wanted.setdefault(e, []).append(t)
        novel = nv.render_novel_views(store, wanted)
    lp, status = load_lpips(dev, lpips_weights)
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    per = {"a": [], "b": []}
    shown = 0
    for start in range(0, len(take), 4):
        items = take[start : start + 4]
        batch = source.batch_of(items)
        if novel is not None:
            batch = _with_novel(batch, source, items, novel, ca)
        batch = batch.to(dev)
        ra = _evaluate(la.model, batch, lp, novel is not None)
        rb = _evaluate(lb.model, batch, lp, novel is not None)
        per["a"] += ra[0]
        per["b"] += rb[0]
        for i in range(batch.context_rgb.shape[0]):
            if shown >= images:
                break
            img = _sample_image(
                ra[4][i].cpu().numpy(),
                ra[5][i].cpu().numpy(),
                ra[1][i].cpu().numpy(),
                ra[2][i].cpu().numpy(),
                rb[1][i].cpu().numpy(),
                rb[2][i].cpu().numpy(),
            )
            from PIL import Image

            big = Image.fromarray(img).resize((img.shape[1] * 3, img.shape[0] * 3), Image.NEAREST)
            with atomic_path(out / "images" / f"sample_{shown:02d}.png") as tmp:
                big.save(tmp, format="PNG")
            shown += 1
    table: dict[str, dict[str, Any]] = {}
    for name, rows in per.items():
        table[name] = {}
        for view in VIEWS:
            for m in METRICS:
                k = f"{m}_{view}"
                table[name][k] = summarize([r[k] for r in rows]) if rows and k in rows[0] else None
    global_cam = source.cams[len(source.agent_cams)]
    result = {
        "format": COMPARE_FORMAT,
        "a": str(a),
        "b": str(b),
        "data": str(data),
        "task": store.spec.task,
        "episodes": eps,
        "episode_seeds": [int(store.episodes[e]["seed"]) for e in eps],
        "frames": len(take),
        "heldout_rule": "every store episode whose seed is not a training seed of a or b (for this task)",
        "reference_views": list(store.spec.agent_cameras),
        "global_view": {
            "camera": global_cam,
            "note": "same pose in every episode; a render target at finetuning",
        },
        "novel_view": {"available": True, **novel.info}
        if novel is not None
        else {"available": False, "reason": reason},
        "lpips": {
            "available": lp is not None,
            "reason": status.reason,
            "net": status.net,
            "backbone": status.backbone,
        },
        "table": table,
        "per_frame": per,
    }
    atomic_write_json(out / "compare.json", result)
    atomic_write_text(out / "compare.md", format_table(result))
    return result


def format_table(result: dict[str, Any]) -> str:
    def cell(v, k):
        if v is None:
            return "unavailable"
        return f"{v:.3f}" if k.startswith(("ssim", "lpips", "depth")) else f"{v:.2f}"

    lines = ["| model | view | PSNR | SSIM | LPIPS | depth err (m) |", "|---|---|---|---|---|---|"]
    for name in ("a", "b"):
        row = result["table"][name]
        for view in VIEWS:
            cells = " | ".join(cell(row.get(f"{m}_{view}"), m) for m in METRICS)
            lines.append(f"| {name}: {Path(result[name]).name} | {VIEW_NAMES[view]} | {cells} |")
    lines.append("")
    lines.append(
        f"{result['frames']} frames from held-out episodes {result['episodes']} (seeds "
        f"{result['episode_seeds']}: no seed either model trained on); reference views "
        f"{result['reference_views']}."
    )
    lines.append(
        f"Global camera {result['global_view']['camera']!r}: same pose in every episode and a render "
        "target at finetuning, so not a novel view."
    )
    nv_info = result["novel_view"]
    if nv_info["available"]:
        lines.append(
            f"Novel camera: {nv_info['rule']}; {nv_info['min_distance_to_store_cameras_m']} m from the "
            "nearest store camera; rendered by replaying each episode in the simulator."
        )
    else:
        lines.append(f"Novel camera unavailable: {nv_info['reason']}.")
    if not result["lpips"]["available"]:
        lines.append(f"LPIPS unavailable: {result['lpips']['reason']}.")
    lines.append(
        "Images: rows ref 0 .. ref V-1 (every agent camera), global, novel (when rendered); columns ground truth, render A, render B, depth GT, A, B."
    )
    return "\n".join(lines) + "\n"
