"""Training curves from metrics.jsonl as a PNG (PIL only, so no plotting dependency is needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gaudp.errors import BadInputError
from gaudp.io import atomic_path

DEFAULT_KEYS = ("l_rgb", "psnr_heldout", "l_depth", "pose_trans_m")


def read_metrics(path: str | Path) -> list[dict]:
    path = Path(path)
    if path.is_dir():
        path = path / "metrics.jsonl"
    if not path.is_file():
        raise BadInputError(f"no metrics.jsonl at {path}", field="run")
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average that ignores NaN (steps where a key was not logged)."""
    ok = np.isfinite(y)
    c = np.cumsum(np.where(ok, y, 0.0))
    n = np.cumsum(ok)
    lo = np.maximum(np.arange(len(y)) - window, -1)
    s = c - np.where(lo >= 0, c[lo.clip(0)], 0.0)
    k = n - np.where(lo >= 0, n[lo.clip(0)], 0)
    return np.where(k > 0, s / np.maximum(k, 1), np.nan)


def plot_curves(run: str | Path, out: str | Path, keys=DEFAULT_KEYS, window: int = 25) -> Path:
    """One panel per key (raw in grey, moving average in colour), steps on x. Returns `out`."""
    from PIL import Image, ImageDraw

    rows = read_metrics(run)
    steps = np.array([r["step"] for r in rows], float)
    W, H, pad = 360, 200, 30
    img = Image.new("RGB", (W * len(keys), H), "white")
    d = ImageDraw.Draw(img)
    for i, key in enumerate(keys):
        y = np.array([r.get(key, np.nan) for r in rows], float)
        x0 = i * W
        d.text((x0 + pad, 5), key, fill="black")
        if not np.isfinite(y).any():
            d.text((x0 + pad, H // 2), "not logged", fill="grey")
            continue
        lo, hi = np.nanpercentile(y, 1), np.nanpercentile(y, 99)
        hi = hi if hi > lo else lo + 1e-6
        px = x0 + pad + (steps - steps[0]) / max(steps[-1] - steps[0], 1) * (W - 2 * pad)
        d.rectangle([x0 + pad, pad, x0 + W - pad, H - pad], outline="black")
        d.text((x0 + 2, pad), f"{hi:.3g}", fill="black")
        d.text((x0 + 2, H - pad - 10), f"{lo:.3g}", fill="black")
        d.text((x0 + W - pad - 40, H - pad + 5), f"step {int(steps[-1])}", fill="black")
        for yy, colour in ((y, (190, 190, 190)), (smooth(y, window), (200, 40, 40))):
            py = H - pad - (np.clip(yy, lo, hi) - lo) / (hi - lo) * (H - 2 * pad)
            pts = [(float(a), float(b)) for a, b, v in zip(px, py, yy, strict=True) if np.isfinite(v)]
            if len(pts) > 1:
                d.line(pts, fill=colour, width=1 if colour[0] == 190 else 2)
    out = Path(out)
    with atomic_path(out) as tmp:
        img.save(tmp, format="PNG")
    return out
