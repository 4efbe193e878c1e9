"""Compare two reconstructors (e.g. pretrained vs finetuned) on held-out episodes, as the paper's Table 3.

Each model reconstructs from two reference views (the first two agent cameras; view 0 = agent 0) and
is rendered at the reference views and at the novel global camera with ground-truth relative poses.
Reported: PSNR, SSIM, LPIPS (or "unavailable" with the reason) and median absolute depth error in
metres (where the render is opaque and the ground truth valid), plus side-by-side images.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaudp.errors import BadInputError, MismatchError
from gaudp.io import atomic_path, atomic_write_json, atomic_write_text
from gaudp.recon import checkpoint as ckpt
from gaudp.recon.data import EpisodeBatches, ReconBatch
from gaudp.recon.metrics import Lpips, depth_abs_error, lpips_status, psnr, ssim, summarize
from gaudp.recon.train import render, resolve_device

REFERENCE_VIEWS = 2


def heldout_episodes(num_episodes: int, meta: dict[str, Any]) -> list[int]:
    """The validation split the finetuning run held out (same rule and seed), else the default split."""
    from gaudp.data.sampler import split_episodes

    if meta.get("heldout_episodes") is not None:
        return [int(e) for e in meta["heldout_episodes"] if int(e) < num_episodes]
    train = meta.get("train") or {}
    ratio = float(train.get("val_ratio", 0.1)) or 0.1
    _, val = split_episodes(num_episodes, val_ratio=ratio, seed=int(train.get("seed", 0)))
    return val


@dataclass
class ModelScores:
    psnr_ref: list[float]
    ssim_ref: list[float]
    psnr_novel: list[float]
    ssim_novel: list[float]
    depth_ref: list[float]
    depth_novel: list[float]
    lpips_ref: list[float]
    lpips_novel: list[float]


def _evaluate(model, batch: ReconBatch, lp: Lpips | None):
    """-> per-sample metrics dict, rendered rgb (B, R, H, W, 3), depth (B, R, H, W), alpha."""
    cfg = model.cfg
    ctx_rgb, ctx_K = batch.context_rgb[:, :REFERENCE_VIEWS], batch.context_K[:, :REFERENCE_VIEWS]
    sel = list(range(REFERENCE_VIEWS)) + [batch.num_context]  # refs + the first non-agent (global) camera
    with torch.inference_mode():
        model.eval()
        g = model(ctx_rgb, ctx_K)
        out = render(g, batch.render_K[:, sel], batch.render_cam0_from_cam[:, sel], cfg)
    pred = out.rgb.permute(0, 1, 4, 2, 3).clamp(0, 1)
    gt = batch.render_rgb[:, sel]
    gt_depth = batch.render_depth[:, sel]
    p, s = psnr(pred, gt), ssim(pred, gt)
    lps = lp(pred.flatten(0, 1), gt.flatten(0, 1)).reshape(p.shape) if lp is not None else None
    rows = []
    for b in range(p.shape[0]):
        row = {"psnr_ref": p[b, :REFERENCE_VIEWS].mean().item(), "ssim_ref": s[b, :REFERENCE_VIEWS].mean().item(),
               "psnr_novel": p[b, -1].item(), "ssim_novel": s[b, -1].item()}
        mask = out.alpha[b] > 0.5
        row["depth_ref"] = depth_abs_error(out.depth[b, :REFERENCE_VIEWS], gt_depth[b, :REFERENCE_VIEWS],
                                           mask[:REFERENCE_VIEWS])
        row["depth_novel"] = depth_abs_error(out.depth[b, -1], gt_depth[b, -1], mask[-1])
        if lps is not None:
            row["lpips_ref"] = lps[b, :REFERENCE_VIEWS].mean().item()
            row["lpips_novel"] = lps[b, -1].item()
        rows.append(row)
    return rows, out.rgb.clamp(0, 1), out.depth, out.alpha, gt, gt_depth


def _depth_image(d: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Depth (H, W) metres -> (H, W, 3) uint8, near bright, invalid black."""
    t = np.clip((hi - d) / max(hi - lo, 1e-6), 0, 1)
    img = np.stack([t, t ** 2, 1 - t], -1) * (d > 0)[..., None]
    return (img * 255).astype(np.uint8)


def _sample_image(gt, gt_depth, ra, da, rb, db) -> np.ndarray:
    """Rows: ref 0, ref 1, novel. Columns: ground truth (= the input for the refs), render A, render B,
    depth GT, depth A, depth B."""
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


def compare(a: str | Path, b: str | Path, data: str | Path, out: str | Path, frames_per_episode: int = 4,
            max_episodes: int | None = None, device: str = "auto", seed: int = 0, images: int = 4) -> dict[str, Any]:
    """Score checkpoints `a` and `b` on held-out episodes of the store at `data`; write results to `out`."""
    from gaudp.data.store import EpisodeStore

    dev = resolve_device(device)
    la, lb = ckpt.load_checkpoint(a, device=dev), ckpt.load_checkpoint(b, device=dev)
    ca, cb = la.model.cfg, lb.model.cfg
    if (ca.image_height, ca.image_width) != (cb.image_height, cb.image_width):
        raise MismatchError(f"compare: --a takes {ca.image_height}x{ca.image_width} images, --b "
                            f"{cb.image_height}x{cb.image_width}; compare models of one size")
    store = EpisodeStore.open(data)
    if len(store.spec.agent_cameras) < REFERENCE_VIEWS:
        raise MismatchError(f"--data: need >= {REFERENCE_VIEWS} agent cameras, store has {store.spec.agent_cameras}")
    if len(store.spec.cameras) <= len(store.spec.agent_cameras):
        raise MismatchError("--data: the store has no global (non-agent) camera to serve as the novel view")
    eps = heldout_episodes(len(store), lb.meta)
    if not eps:
        raise BadInputError(f"--data: {data} has {len(store)} episode(s); need >= 2 to hold one out")
    if max_episodes is not None:
        eps = eps[:max_episodes]
    # frames: evenly spaced over each episode, never only the first (static) frames
    lengths = [int(store.episodes[e]["length"]) for e in eps]
    stride = max(1, min(lengths) // max(frames_per_episode, 1))
    source = EpisodeBatches(store, eps, ca, frame_stride=stride)
    rng = np.random.default_rng(seed)
    n = len(source)
    take = sorted(rng.choice(n, size=min(n, frames_per_episode * len(eps)), replace=False).tolist())
    status = lpips_status()
    lp = Lpips(dev) if status.available else None
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    per = {"a": [], "b": []}
    shown = 0
    for start in range(0, len(take), 4):
        batch = source.batch_of(take[start:start + 4]).to(dev)
        ra = _evaluate(la.model, batch, lp)
        rb = _evaluate(lb.model, batch, lp)
        per["a"] += ra[0]
        per["b"] += rb[0]
        for i in range(batch.context_rgb.shape[0]):
            if shown >= images:
                break
            img = _sample_image(ra[4][i].cpu().numpy(), ra[5][i].cpu().numpy(), ra[1][i].cpu().numpy(),
                                ra[2][i].cpu().numpy(), rb[1][i].cpu().numpy(), rb[2][i].cpu().numpy())
            from PIL import Image

            big = Image.fromarray(img).resize((img.shape[1] * 3, img.shape[0] * 3), Image.NEAREST)
            with atomic_path(out / "images" / f"sample_{shown:02d}.png") as tmp:
                big.save(tmp, format="PNG")
            shown += 1
    keys = ["psnr_ref", "ssim_ref", "lpips_ref", "psnr_novel", "ssim_novel", "lpips_novel", "depth_ref", "depth_novel"]
    table: dict[str, dict[str, Any]] = {}
    for name, rows in per.items():
        table[name] = {}
        for k in keys:
            if k.startswith("lpips") and lp is None:
                table[name][k] = None
            else:
                table[name][k] = summarize([r[k] for r in rows])
    result = {
        "a": str(a), "b": str(b), "data": str(data), "episodes": eps, "frames": len(take),
        "reference_views": list(store.spec.agent_cameras[:REFERENCE_VIEWS]),
        "novel_view": source.cams[len(source.agent_cams)], "lpips": {"available": lp is not None, "reason": status.reason},
        "table": table, "per_frame": per,
    }
    atomic_write_json(out / "compare.json", result)
    atomic_write_text(out / "compare.md", format_table(result))
    return result


def format_table(result: dict[str, Any]) -> str:
    def cell(v, k):
        if v is None:
            return "unavailable"
        return f"{v:.3f}" if k.startswith(("ssim", "lpips", "depth")) else f"{v:.2f}"

    cols = [("psnr_ref", "PSNR ref"), ("ssim_ref", "SSIM ref"), ("lpips_ref", "LPIPS ref"),
            ("psnr_novel", "PSNR novel"), ("ssim_novel", "SSIM novel"), ("lpips_novel", "LPIPS novel"),
            ("depth_ref", "depth err ref (m)"), ("depth_novel", "depth err novel (m)")]
    lines = ["| model | " + " | ".join(c[1] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for name in ("a", "b"):
        row = result["table"][name]
        lines.append(f"| {name}: {Path(result[name]).name} | " + " | ".join(cell(row[k], k) for k, _ in cols) + " |")
    lines.append("")
    lines.append(f"{result['frames']} frames from held-out episodes {result['episodes']}; reference views "
                 f"{result['reference_views']}, novel view {result['novel_view']!r}.")
    if not result["lpips"]["available"]:
        lines.append(f"LPIPS unavailable: {result['lpips']['reason']}.")
    lines.append("Images: rows ref 0, ref 1, novel; columns ground truth, render A, render B, depth GT, A, B.")
    return "\n".join(lines) + "\n"
