"""The episode store: one zarr group per expert episode under a manifest that is the only truth.

Why this shape: a directory-per-episode layout lets an episode be written completely in a private
temp directory and then *published* by one rename plus one atomic manifest rewrite under a file
lock. Readers look only at the manifest, so a process killed at any instant leaves either the old
store or the new one; leftovers (temp dirs, a renamed dir whose manifest update never happened)
are invisible and are removed by `EpisodeStore.clean()` when a writer opens the store again.
Several collection workers can publish into one store concurrently (the lock serialises commits).

Layout::

    PATH/store.json                  manifest (format, task, profile, cameras, episodes, failures)
    PATH/.lock                       commit lock
    PATH/episodes/<name>/            zarr v3 group of one episode (attrs = metadata)
        rgb/<cam>      (T, H, W, 3) uint8        depth/<cam>          (T, H, W) float32 metres
        K/<cam>        (T, 3, 3) float32         world_from_cam/<cam> (T, 4, 4) float32 (OpenCV)
        qpos           (T, A, 9) float32         state   (T, A*8) float32  (7 arm joints + gripper cmd)
        action         (T, A*8) float32          (7 absolute joint targets + gripper in [-1, 1])
    PATH/tmp/                        episodes being written (never read)

Frame t is the observation *before* action t (RoboFactory's convention), so every array has T rows.
Every chunk carries a CRC32C, so a flipped or truncated chunk is a one-line CorruptArtifactError.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gaudp.errors import BadInputError, CorruptArtifactError, MismatchError
from gaudp.io import atomic_write_json, package_versions

FORMAT_NAME = "gaudp-episodes"
FORMAT_VERSION = 1
MANIFEST = "store.json"
PER_CAMERA_KEYS = ("rgb", "depth", "K", "world_from_cam")


@dataclass
class StoreSpec:
    """What every episode in a store shares; a store of another spec is refused, never mixed."""

    task: str
    profile: str
    num_arms: int
    cameras: dict[str, tuple[int, int]]  # name -> (height, width)
    agent_cameras: list[str]  # per-agent camera names in agent order (policy inputs)

    def __post_init__(self) -> None:
        if self.num_arms < 1:
            raise BadInputError(f"StoreSpec.num_arms: expected >= 1, got {self.num_arms}")
        self.cameras = {k: (int(v[0]), int(v[1])) for k, v in self.cameras.items()}
        missing = [c for c in self.agent_cameras if c not in self.cameras]
        if missing:
            raise BadInputError(f"StoreSpec.agent_cameras: {missing} not among cameras {list(self.cameras)}")

    def to_json(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "profile": self.profile,
            "num_arms": self.num_arms,
            "cameras": {k: list(v) for k, v in self.cameras.items()},
            "agent_cameras": list(self.agent_cameras),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> StoreSpec:
        return cls(d["task"], d["profile"], int(d["num_arms"]), d["cameras"], list(d["agent_cameras"]))


@dataclass
class Episode:
    """One episode in memory, as written to and read from the store. T steps, A arms."""

    seed: int
    success: bool
    rgb: dict[str, np.ndarray]  # cam -> (T, H, W, 3) uint8
    depth: dict[str, np.ndarray]  # cam -> (T, H, W) float32 metres
    K: dict[str, np.ndarray]  # cam -> (T, 3, 3)
    world_from_cam: dict[str, np.ndarray]  # cam -> (T, 4, 4)
    qpos: np.ndarray  # (T, A, 9)
    state: np.ndarray  # (T, A*8)
    action: np.ndarray  # (T, A*8)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(self.action.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """Flat {zarr path: array} view, the unit of writing and exact comparison."""
        out: dict[str, np.ndarray] = {"qpos": self.qpos, "state": self.state, "action": self.action}
        for key in PER_CAMERA_KEYS:
            for cam, arr in getattr(self, key).items():
                out[f"{key}/{cam}"] = arr
        return out


_DTYPES = {
    "rgb": np.uint8,
    "depth": np.float32,
    "K": np.float32,
    "world_from_cam": np.float32,
    "qpos": np.float32,
    "state": np.float32,
    "action": np.float32,
}


def _check_episode(ep: Episode, spec: StoreSpec) -> None:
    T, A = ep.length, spec.num_arms
    if T < 1:
        raise BadInputError("episode: expected at least one step, got 0")
    want = {"qpos": (T, A, 9), "state": (T, A * 8), "action": (T, A * 8)}
    for cam, (h, w) in spec.cameras.items():
        want.update(
            {
                f"rgb/{cam}": (T, h, w, 3),
                f"depth/{cam}": (T, h, w),
                f"K/{cam}": (T, 3, 3),
                f"world_from_cam/{cam}": (T, 4, 4),
            }
        )
    got = {k: tuple(v.shape) for k, v in ep.arrays().items()}
    if set(got) != set(want):
        raise BadInputError(f"episode arrays: expected keys {sorted(want)}, got {sorted(got)}")
    bad = {k: (got[k], want[k]) for k in want if got[k] != want[k]}
    if bad:
        k, (g, w) = next(iter(bad.items()))
        raise BadInputError(f"episode array {k}: expected shape {w}, got {g}")


def _chunks(path: str, shape: tuple[int, ...]) -> tuple[int, ...]:
    """Chunk along time only, ~1-2 MB per chunk for images (Diffusion Policy's replay-buffer rule)."""
    per_step = int(np.prod(shape[1:])) if len(shape) > 1 else 1
    steps = max(1, min(shape[0], (1 << 21) // max(per_step, 1)))
    return (steps, *shape[1:])


def _codecs():
    from zarr.codecs import BloscCodec, Crc32cCodec

    return [BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle"), Crc32cCodec()]


def _fsync_tree(root: Path) -> None:
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            with open(os.path.join(dirpath, f), "rb") as fh:
                os.fsync(fh.fileno())
        with contextlib.suppress(OSError):
            fd = os.open(dirpath, os.O_RDONLY)
            os.fsync(fd)
            os.close(fd)


def episode_name(seed: int) -> str:
    return f"ep_{int(seed):07d}"


class EpisodeStore:
    """A store directory. `create_or_open` for writers, `open` (read-only use) for readers."""

    def __init__(self, path: str | os.PathLike, manifest: dict[str, Any]):
        self.path = Path(path)
        self._manifest = manifest
        self.spec = StoreSpec.from_json(manifest["spec"])

    # -- opening ------------------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | os.PathLike) -> EpisodeStore:
        """Open an existing store; missing, unreadable or too-new manifests are one-line errors."""
        path = Path(path)
        manifest = _read_manifest(path)
        if manifest is None:
            raise BadInputError(f"{path}: not an episode store (no {MANIFEST})")
        return cls(path, manifest)

    @classmethod
    def create_or_open(cls, path: str | os.PathLike, spec: StoreSpec) -> EpisodeStore:
        """Open for writing; the existing store must have this exact task/profile/cameras spec.

        Nothing is modified when the check fails. A non-empty directory that is not a store is refused.
        """
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise BadInputError(f"{path}: exists and is not a directory", field="out")
        manifest = _read_manifest(path)
        if manifest is None:
            if path.exists() and any(path.iterdir()):
                raise BadInputError(f"{path}: directory is not empty and holds no {MANIFEST}", field="out")
            path.mkdir(parents=True, exist_ok=True)
            manifest = {
                "format": FORMAT_NAME,
                "format_version": FORMAT_VERSION,
                "spec": spec.to_json(),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "package_versions": package_versions(),
                "episodes": [],
                "failed": [],
            }
            atomic_write_json(path / MANIFEST, manifest)
        else:
            have = StoreSpec.from_json(manifest["spec"])
            for key in ("task", "profile", "num_arms", "cameras", "agent_cameras"):
                a, b = getattr(have, key), getattr(spec, key)
                if a != b:
                    raise MismatchError(
                        f"{path}: store holds {key}={a!r}, this run has {key}={b!r}", field="out"
                    )
        store = cls(path, manifest)
        store.verify_layout()
        return store

    # -- manifest views -----------------------------------------------------------------------
    def refresh(self) -> None:
        m = _read_manifest(self.path)
        if m is None:
            raise CorruptArtifactError(f"{self.path / MANIFEST}: missing")
        self._manifest = m

    @property
    def manifest(self) -> dict[str, Any]:
        return self._manifest

    @property
    def episodes(self) -> list[dict[str, Any]]:
        """Committed episodes' metadata, in commit order."""
        return list(self._manifest["episodes"])

    def __len__(self) -> int:
        return len(self._manifest["episodes"])

    @property
    def failed(self) -> list[dict[str, Any]]:
        return list(self._manifest.get("failed", []))

    def tried_seeds(self) -> set[int]:
        return {int(e["seed"]) for e in self._manifest["episodes"]} | {int(e["seed"]) for e in self.failed}

    def verify_layout(self) -> None:
        """Every manifest entry has its episode directory with zarr metadata (cheap; no decoding)."""
        for e in self._manifest["episodes"]:
            d = self.path / "episodes" / e["name"]
            if not (d / "zarr.json").is_file():
                raise CorruptArtifactError(f"{d}: episode listed in {MANIFEST} is missing or truncated")

    # -- writing ------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _lock(self):
        from filelock import FileLock

        with FileLock(str(self.path / ".lock")):
            yield

    def clean(self) -> list[str]:
        """Remove leftovers of killed writers; call only when no other writer is running."""
        removed = []
        with self._lock():
            self.refresh()
            listed = {e["name"] for e in self._manifest["episodes"]}
            tmp = self.path / "tmp"
            if tmp.exists():
                for d in tmp.iterdir():
                    shutil.rmtree(d, ignore_errors=True)
                    removed.append(str(d))
            eps = self.path / "episodes"
            if eps.exists():
                for d in eps.iterdir():
                    if d.name not in listed:
                        shutil.rmtree(d, ignore_errors=True)
                        removed.append(str(d))
        return removed

    def write_episode(self, ep: Episode, max_episodes: int | None = None) -> bool:
        """Write `ep` privately, then publish it atomically. False if the store is already full
        (`max_episodes`) or the seed is already stored; the store is then unchanged."""
        import zarr

        _check_episode(ep, self.spec)
        name = episode_name(ep.seed)
        tmp = self.path / "tmp" / f"{name}.{os.getpid()}.{uuid.uuid4().hex[:8]}"
        tmp.parent.mkdir(parents=True, exist_ok=True)
        try:
            g = zarr.open_group(str(tmp), mode="w", zarr_format=3)
            for key, arr in ep.arrays().items():
                dtype = _DTYPES[key.split("/")[0]]
                a = np.ascontiguousarray(arr, dtype=dtype)
                # write_empty_chunks: every chunk exists on disk, so a missing file always means damage
                z = g.create_array(
                    key,
                    shape=a.shape,
                    dtype=dtype,
                    chunks=_chunks(key, a.shape),
                    compressors=_codecs(),
                    config={"write_empty_chunks": True},
                )
                z[...] = a
            meta = {
                "format_version": FORMAT_VERSION,
                **self.spec.to_json(),
                "seed": int(ep.seed),
                "success": bool(ep.success),
                "length": ep.length,
                "package_versions": package_versions(),
                **{k: v for k, v in ep.meta.items() if k not in ("seed", "success", "length")},
            }
            g.attrs.update(json.loads(json.dumps(meta, default=_jsonable)))
            _fsync_tree(tmp)
            with self._lock():
                self.refresh()
                listed = {e["name"] for e in self._manifest["episodes"]}
                full = max_episodes is not None and len(listed) >= max_episodes
                if name in listed or full:
                    return False
                dest = self.path / "episodes" / name
                dest.parent.mkdir(parents=True, exist_ok=True)
                if dest.exists():  # an orphan of a writer killed between rename and manifest update
                    shutil.rmtree(dest)
                os.replace(tmp, dest)
                entry = {"name": name, "seed": int(ep.seed), "success": bool(ep.success), "length": ep.length}
                entry.update({k: meta[k] for k in ("timings",) if k in meta})
                m = dict(self._manifest)
                m["episodes"] = [*self._manifest["episodes"], entry]
                m["failed"] = [f for f in self._manifest.get("failed", []) if int(f["seed"]) != int(ep.seed)]
                atomic_write_json(self.path / MANIFEST, m)
                self._manifest = m
                return True
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def record_failure(self, seed: int, reason: str = "", length: int | None = None) -> None:
        """Remember a failed expert seed so a resumed run does not repeat it (it is not an episode)."""
        with self._lock():
            self.refresh()
            if int(seed) in self.tried_seeds():
                return
            m = dict(self._manifest)
            m["failed"] = [*m.get("failed", []), {"seed": int(seed), "reason": reason, "length": length}]
            atomic_write_json(self.path / MANIFEST, m)
            self._manifest = m

    # -- reading ------------------------------------------------------------------------------
    def _group(self, name: str):
        import zarr

        d = self.path / "episodes" / name
        try:
            return zarr.open_group(str(d), mode="r")
        except Exception as e:  # noqa: BLE001 - any zarr failure here means a damaged store
            raise CorruptArtifactError(f"{d}: cannot open episode ({type(e).__name__}: {e})") from None

    def episode_meta(self, index: int) -> dict[str, Any]:
        e = self._manifest["episodes"][index]
        return dict(self._group(e["name"]).attrs)

    def read_array(self, index: int, key: str, sl: slice | None = None) -> np.ndarray:
        """One array of one episode (e.g. key 'rgb/head_camera_agent0'), optionally a time slice."""
        name = self._manifest["episodes"][index]["name"]
        g = self._group(name)
        where = self.path / "episodes" / name / key
        try:
            z = g[key]
        except KeyError:
            raise CorruptArtifactError(f"{where}: array missing") from None
        if z.nchunks_initialized != z.nchunks:
            raise CorruptArtifactError(f"{where}: {z.nchunks - z.nchunks_initialized} chunk(s) missing")
        try:
            return np.asarray(z[sl] if sl is not None else z[...])
        except Exception as e:  # noqa: BLE001 - checksum mismatch, truncated or undecodable chunk
            raise CorruptArtifactError(f"{where}: unreadable chunk ({e})") from None

    def read_episode(self, index: int) -> Episode:
        """The whole episode back, exactly as written."""
        spec = self.spec
        get = lambda k: self.read_array(index, k)  # noqa: E731
        per = {key: {cam: get(f"{key}/{cam}") for cam in spec.cameras} for key in PER_CAMERA_KEYS}
        attrs = self.episode_meta(index)
        meta = {k: v for k, v in attrs.items() if k not in ("seed", "success")}
        return Episode(
            seed=int(attrs["seed"]),
            success=bool(attrs["success"]),
            qpos=get("qpos"),
            state=get("state"),
            action=get("action"),
            meta=meta,
            **per,
        )

    def verify(self) -> None:
        """Decode every chunk of every episode (checksums included); raise on the first damage."""
        self.verify_layout()
        for i in range(len(self)):
            for key in ("qpos", "state", "action"):
                self.read_array(i, key)
            for key in PER_CAMERA_KEYS:
                for cam in self.spec.cameras:
                    self.read_array(i, f"{key}/{cam}")

    def summary(self) -> dict[str, Any]:
        """What `dataset info` prints."""
        eps = self._manifest["episodes"]
        lengths = [int(e["length"]) for e in eps]
        return {
            "path": str(self.path),
            "task": self.spec.task,
            "profile": self.spec.profile,
            "arms": self.spec.num_arms,
            "episodes": len(eps),
            "steps": int(sum(lengths)),
            "success": int(sum(bool(e["success"]) for e in eps)),
            "failed_expert_seeds": len(self._manifest.get("failed", [])),
            "length_min_mean_max": (min(lengths), float(np.mean(lengths)), max(lengths)) if lengths else None,
            "cameras": {k: f"{w}x{h}" for k, (h, w) in self.spec.cameras.items()},
            "agent_cameras": list(self.spec.agent_cameras),
            "format_version": self._manifest["format_version"],
        }


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _read_manifest(path: Path) -> dict[str, Any] | None:
    f = path / MANIFEST
    if not f.exists():
        return None
    try:
        m = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CorruptArtifactError(
            f"{f}: manifest is not valid JSON ({e.msg if hasattr(e, 'msg') else e})"
        ) from None
    if not isinstance(m, dict) or m.get("format") != FORMAT_NAME:
        raise CorruptArtifactError(f"{f}: not a {FORMAT_NAME} manifest")
    v = m.get("format_version")
    if not isinstance(v, int):
        raise CorruptArtifactError(f"{f}: format_version missing")
    if v > FORMAT_VERSION:
        raise MismatchError(
            f"{f}: store format version {v} is newer than this code's {FORMAT_VERSION}; upgrade gaudp"
        )
    for key in ("spec", "episodes"):
        if key not in m:
            raise CorruptArtifactError(f"{f}: manifest lacks {key!r}")
    try:
        StoreSpec.from_json(m["spec"])
    except (KeyError, TypeError, ValueError) as e:
        raise CorruptArtifactError(f"{f}: bad spec ({e})") from None
    return m
