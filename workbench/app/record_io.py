"""EpisodeRecord <-> one .npz file: our own replay format for the workbench (not .rrd, which is view-only).

Layout: every numpy array lives under a slash path (`steps/12/rgb/head_camera_agent0`); everything else
(scalars, strings, lists, nested dicts) goes into one JSON header whose array leaves are placeholders
`{"__array__": path}`. So any nesting in `StepRecord.info` / `EpisodeRecord.meta` round-trips. Loading
never unpickles (allow_pickle=False) and checks the structure, raising CorruptArtifactError on a bad file.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from gaudp.errors import BadInputError, CorruptArtifactError
from gaudp.io import atomic_path, package_versions
from gaudp.types import Camera, EpisodeRecord, StepRecord

FORMAT = "gaudp-episode-record"
VERSION = 1
_HEADER = "__header__"
_ARRAY = "__array__"
_STEP_FIELDS = (
    "rgb",
    "depth",
    "qpos",
    "action",
    "predicted_chunk",
    "gaussians",
    "gaussians_frame_world_from",
    "dispatched",
    "info",
)


def _pack(obj: Any, path: str, arrays: dict[str, np.ndarray]) -> Any:
    """Replace arrays in a JSON-ish tree by placeholders, collecting them in `arrays`."""
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise BadInputError(f"record field {path}: object arrays cannot be saved")
        if path in arrays:
            raise BadInputError(f"record field {path}: two entries map to the same array path")
        arrays[path] = obj
        return {_ARRAY: path}
    if hasattr(obj, "detach") and hasattr(obj, "cpu"):  # torch tensor slipped into info/meta
        return _pack(obj.detach().cpu().numpy(), path, arrays)
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise BadInputError(f"record field {path}: dict keys must be strings, got {k!r}")
            out[k] = _pack(v, f"{path}/{k}", arrays)
        return out
    if isinstance(obj, (list, tuple)):
        return [_pack(v, f"{path}/{i}", arrays) for i, v in enumerate(obj)]
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise BadInputError(f"record field {path}: cannot save a value of type {type(obj).__name__}")


def _unpack(obj: Any, arrays: dict[str, np.ndarray], where: str) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {_ARRAY}:
            key = obj[_ARRAY]
            if key not in arrays:
                raise CorruptArtifactError(f"{where}: header names array {key!r} that the file does not hold")
            return arrays[key]
        return {k: _unpack(v, arrays, where) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unpack(v, arrays, where) for v in obj]
    return obj


def record_to_tree(record: EpisodeRecord) -> tuple[dict, dict[str, np.ndarray]]:
    """The JSON header and the flat array table that `save_record` writes."""
    arrays: dict[str, np.ndarray] = {}
    cams = {}
    for name, cam in record.cameras.items():
        cams[name] = {
            "K": _pack(np.asarray(cam.K, dtype=np.float64), f"cameras/{name}/K", arrays),
            "world_from_cam": _pack(
                np.asarray(cam.world_from_cam, dtype=np.float64), f"cameras/{name}/world_from_cam", arrays
            ),
            "width": int(cam.width),
            "height": int(cam.height),
            "name": cam.name,
        }
    steps = []
    for i, s in enumerate(record.steps):
        entry: dict[str, Any] = {
            "step": int(s.step),
            "success": bool(s.success),
            "policy_latency_s": None if s.policy_latency_s is None else float(s.policy_latency_s),
        }
        for f in _STEP_FIELDS:
            entry[f] = _pack(getattr(s, f), f"steps/{i}/{f}", arrays)
        steps.append(entry)
    header = {
        "format": FORMAT,
        "version": VERSION,
        "package_versions": package_versions(),
        "task": record.task,
        "seed": int(record.seed),
        "agent_names": list(record.agent_names),
        "success": bool(record.success),
        "source": record.source,
        "cameras": cams,
        "meta": _pack(record.meta, "meta", arrays),
        "steps": steps,
    }
    return header, arrays


def save_record(record: EpisodeRecord, path: str | os.PathLike, compress: bool = False) -> Path:
    """Write `record` atomically. `compress` trades save/load time (~5x slower) for ~2-4x smaller files."""
    path = Path(path)
    if path.suffix != ".npz":
        raise BadInputError(f"save_record path: expected a .npz file name, got {path.name!r}")
    header, arrays = record_to_tree(record)
    payload = {_HEADER: np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)}
    payload.update(arrays)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **payload)
    return path


def load_record(path: str | os.PathLike) -> EpisodeRecord:
    """Read a record written by `save_record`; any structural problem is a CorruptArtifactError."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"record: no such file {str(path)!r}")
    try:
        with np.load(path, allow_pickle=False) as z:
            if _HEADER not in z.files:
                raise CorruptArtifactError(f"{path}: not a GauDP episode record (no header)")
            header = json.loads(bytes(z[_HEADER]).decode())
            arrays = {k: z[k] for k in z.files if k != _HEADER}
    except CorruptArtifactError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, UnicodeDecodeError, KeyError) as e:
        raise CorruptArtifactError(f"{path}: unreadable episode record ({type(e).__name__}: {e})") from e
    return tree_to_record(header, arrays, where=str(path))


def tree_to_record(header: dict, arrays: dict[str, np.ndarray], where: str = "record") -> EpisodeRecord:
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise CorruptArtifactError(f"{where}: header format is not {FORMAT!r}")
    v = header.get("version")
    if isinstance(v, int) and v > VERSION:
        raise CorruptArtifactError(
            f"{where}: record format version {v} is newer than this code reads ({VERSION}); upgrade gaudp"
        )
    if v != VERSION:
        raise CorruptArtifactError(f"{where}: record version {v!r}, this code reads {VERSION}")
    try:
        cameras = {}
        for name, c in header["cameras"].items():
            K = np.asarray(_unpack(c["K"], arrays, where), dtype=np.float64)
            T = np.asarray(_unpack(c["world_from_cam"], arrays, where), dtype=np.float64)
            if K.shape != (3, 3) or T.shape != (4, 4):
                raise CorruptArtifactError(f"{where}: camera {name!r} has K {K.shape} / pose {T.shape}")
            cameras[name] = Camera(
                K=K, world_from_cam=T, width=int(c["width"]), height=int(c["height"]), name=c.get("name", "")
            )
        steps = []
        for i, e in enumerate(header["steps"]):
            kw = {f: _unpack(e[f], arrays, where) for f in _STEP_FIELDS}
            for f in ("rgb", "depth", "info"):
                kw[f] = kw[f] if kw[f] is not None else {}
            s = StepRecord(
                step=int(e["step"]), success=bool(e["success"]), policy_latency_s=e["policy_latency_s"], **kw
            )
            _check_step(s, cameras, len(header["agent_names"]), f"{where}: step {i}")
            steps.append(s)
        return EpisodeRecord(
            task=str(header["task"]),
            seed=int(header["seed"]),
            cameras=cameras,
            agent_names=list(header["agent_names"]),
            steps=steps,
            success=bool(header["success"]),
            source=str(header["source"]),
            meta=_unpack(header["meta"], arrays, where),
        )
    except (KeyError, TypeError, AttributeError) as e:
        raise CorruptArtifactError(f"{where}: malformed record header ({type(e).__name__}: {e})") from e


def _check_step(s: StepRecord, cameras: dict[str, Camera], num_agents: int, where: str) -> None:
    for name, img in s.rgb.items():
        cam = cameras.get(name)
        if cam is None or img.shape != (cam.height, cam.width, 3):
            raise CorruptArtifactError(f"{where}: rgb[{name!r}] shape {img.shape} does not match its camera")
    for name, d in s.depth.items():
        cam = cameras.get(name)
        if cam is None or d.shape != (cam.height, cam.width):
            raise CorruptArtifactError(f"{where}: depth[{name!r}] shape {d.shape} does not match its camera")
    for f in ("qpos", "action"):
        a = getattr(s, f)
        if a is not None and (a.ndim != 2 or a.shape[0] != num_agents):
            raise CorruptArtifactError(f"{where}: {f} shape {a.shape}, expected ({num_agents}, D)")
    if s.predicted_chunk is not None and (
        s.predicted_chunk.ndim != 3 or s.predicted_chunk.shape[0] != num_agents
    ):
        raise CorruptArtifactError(
            f"{where}: predicted_chunk shape {s.predicted_chunk.shape}, expected (A, Ta, 8)"
        )
    if s.gaussians is not None:
        need = {"means": 3, "quats": 4, "scales": 3, "colors": 3}
        g = s.gaussians
        if not isinstance(g, dict) or any(k not in g for k in (*need, "opacities")):
            raise CorruptArtifactError(f"{where}: gaussians lack one of means/quats/scales/opacities/colors")
        lead = g["means"].shape[:-1]
        if any(g[k].shape != (*lead, n) for k, n in need.items()) or g["opacities"].shape != lead:
            raise CorruptArtifactError(f"{where}: gaussians fields disagree in shape")
