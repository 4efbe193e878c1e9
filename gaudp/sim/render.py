"""Render every camera of a task at reset to PNG files (the `render` command and `make demo`)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from gaudp.errors import BadInputError
from gaudp.io import atomic_write_bytes, atomic_write_json
from gaudp.sim.observe import DEPTH_QUANTUM_M


def check_writable_dir(out_dir: str | os.PathLike, field: str = "out") -> Path:
    """Create `out_dir` if needed and prove a file can be written there; else a one-line BadInputError."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test-"):
            pass
    except OSError as e:
        raise BadInputError(
            f"cannot write to directory {str(out)!r} ({e.strerror or e})", field=field
        ) from None
    return out


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def depth_preview(depth_m: np.ndarray, max_depth: float | None = None) -> np.ndarray:
    """Colourised depth (H, W, 3) BGR uint8: near = warm; pixels with no hit are black."""
    valid = depth_m > 0
    hi = (
        max_depth
        if max_depth is not None
        else (float(np.percentile(depth_m[valid], 99)) if valid.any() else 1.0)
    )
    norm = np.clip(depth_m / max(hi, 1e-6), 0, 1)
    vis = cv2.applyColorMap(((1 - norm) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    vis[~valid] = 0
    return vis


def write_observation(obs: dict, out_dir: str | os.PathLike) -> list[Path]:
    """Write {cam}_rgb.png, {cam}_depth.png (uint16 millimetres) and {cam}_depth_vis.png for each camera,
    plus cameras.json (K and world_from_cam, OpenCV). Writes are atomic. Returns the written paths."""
    out = check_writable_dir(out_dir)
    written, meta = [], {}
    for name, cam in obs["cameras"].items():
        rgb_path, d_path, v_path = (
            out / f"{name}_rgb.png",
            out / f"{name}_depth.png",
            out / f"{name}_depth_vis.png",
        )
        atomic_write_bytes(rgb_path, _png(cam["rgb"][..., ::-1]))
        mm = np.clip(np.round(cam["depth"] / DEPTH_QUANTUM_M), 0, 65535).astype(np.uint16)
        atomic_write_bytes(d_path, _png(mm))
        atomic_write_bytes(v_path, _png(depth_preview(cam["depth"])))
        written += [rgb_path, d_path, v_path]
        meta[name] = {
            "K": cam["K"],
            "world_from_cam": cam["world_from_cam"],
            "width": int(cam["rgb"].shape[1]),
            "height": int(cam["rgb"].shape[0]),
        }
    atomic_write_json(out / "cameras.json", {"cameras": meta, "qpos": obs["qpos"]})
    written.append(out / "cameras.json")
    return written


def render_task(
    task_id: str,
    seed: int,
    out_dir: str | os.PathLike,
    profile: str = "fast",
    sim_backend: str = "cpu",
    width: int | None = None,
    height: int | None = None,
    perturb=None,
) -> list[Path]:
    """Reset `task_id` with `seed` and write every camera's RGB and depth to `out_dir`. perturb(env, seed),
    e.g. gaudp.evaluate.robustness.make_perturbation(...), is applied after the reset, as evaluation does."""
    from gaudp.sim import check_task, get_observation, get_profile, make_env

    check_task(task_id)
    get_profile(profile)
    check_writable_dir(out_dir)
    env = make_env(
        task_id, profile=profile, render=True, seed=seed, sim_backend=sim_backend, width=width, height=height
    )
    try:
        if perturb is not None:
            perturb(env, seed)
        return write_observation(get_observation(env), out_dir)
    finally:
        env.close()
