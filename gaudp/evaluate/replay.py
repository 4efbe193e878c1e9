"""Replay one evaluated episode: the same seed, checkpoint and protocol as the eval, this time recorded.

An eval keeps one line per episode (seed, success, steps); seeing why an episode failed needs every frame.
Rollouts are deterministic given the seed (reset(seed) fixes the layout, the policy's sampling noise comes
from a generator seeded per episode), so running the episode again under the eval's protocol rebuilds it.
The protocol is what results.json records of the eval's identity (`Protocol.of_result`); a replay goes
through the eval's own source and closed loop (`build_source`, `rollout`) on one torch thread, as eval
workers do.

Replays are cached on disk by `ReplayCache`, keyed by a digest of the checkpoint's files, the seed and the
protocol, so opening the same episode again loads it instead of simulating it. The record file format
belongs to the caller (it passes `save` and `load`), which keeps this module free of any viewer.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gaudp.errors import CorruptArtifactError
from gaudp.types import EpisodeRecord

CACHE_FORMAT = 1  # bump when a replay's contents change for the same key


def default_cache_dir() -> Path:
    """$GAUDP_CACHE/replays, by default ~/.cache/gaudp/replays (beside the simulator's generated assets)."""
    return Path(os.environ.get("GAUDP_CACHE", Path.home() / ".cache" / "gaudp")) / "replays"


@dataclass(frozen=True)
class Protocol:
    """What an eval's episodes depend on besides the checkpoint and the seed.

    inference_steps None: the policy's own; max_steps None: the task's limit; recon_dtype: GauDP's
    reconstructor blocks; threads: torch CPU threads (eval workers run one).
    """

    task: str
    inference_steps: int | None = None
    max_steps: int | None = None
    profile: str = "fast"
    success_check: str = "step"
    recon_dtype: str = "auto"
    robustness: tuple[str, ...] = ()
    device: str = "cpu"
    threads: int = 1

    @classmethod
    def of_result(cls, result: dict) -> Protocol:
        """The protocol of the eval that wrote `result` (a results.json)."""
        device = str(result.get("device") or "cpu")
        return cls(
            task=str(result["task"]),
            inference_steps=result.get("inference_steps"),
            max_steps=result.get("max_steps"),
            profile=str(result.get("profile") or "fast"),
            success_check=str(result.get("success_check") or "step"),
            recon_dtype=str(result.get("recon_dtype") or "auto"),
            robustness=tuple(result.get("robustness") or ()),
            device="cuda" if device.startswith("cuda") else "cpu",
        )

    def as_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "robustness": list(self.robustness)}

    def describe(self) -> str:
        steps = (
            "the policy's own denoising steps"
            if self.inference_steps is None
            else f"{self.inference_steps} denoising steps"
        )
        limit = "the task's step limit" if self.max_steps is None else f"at most {self.max_steps} steps"
        check = (
            "success checked every step"
            if self.success_check == "step"
            else "success checked after each chunk"
        )
        extra = [f"reconstructor {self.recon_dtype}"] if self.recon_dtype != "auto" else []
        if self.robustness:
            extra.append("perturbations " + ", ".join(self.robustness))
        return ", ".join([steps, limit, f"profile {self.profile}", check, *extra, self.device])


# ------------------------------------------------------------------------------------------ cache key

_DIGESTS: dict[tuple, str] = {}


def _files(ckpt_dir: Path) -> list[Path]:
    """The files a policy checkpoint's behaviour depends on: its own, and a GauDP's reconstructor's."""
    from gaudp.policy.checkpoint import recorded_recon_path

    files = sorted(p for p in ckpt_dir.iterdir() if p.is_file())
    try:
        meta = json.loads((ckpt_dir / "meta.json").read_text())
    except (OSError, ValueError):
        return files
    recon = recorded_recon_path(meta, ckpt_dir)
    if recon is not None and recon.exists():
        files += sorted(p for p in recon.iterdir() if p.is_file()) if recon.is_dir() else [recon]
    return files


def checkpoint_digest(ckpt_dir: str | os.PathLike) -> str:
    """sha256 over the checkpoint's files (names and bytes), its reconstructor's included; memoised by
    size and modification time, so a rewritten checkpoint gets a new digest."""
    files = _files(Path(ckpt_dir).resolve())
    stamp = tuple((str(p), p.stat().st_size, p.stat().st_mtime_ns) for p in files)
    if stamp not in _DIGESTS:
        h = hashlib.sha256()
        for p in files:
            h.update(p.name.encode() + b"\0")
            with open(p, "rb") as f:
                for block in iter(lambda f=f: f.read(1 << 20), b""):
                    h.update(block)
        _DIGESTS[stamp] = h.hexdigest()
    return _DIGESTS[stamp]


def replay_key(ckpt_dir: str | os.PathLike, seed: int, protocol: Protocol, depth: bool = False) -> str:
    """What a cached replay is filed under: checkpoint digest + seed + protocol (+ whether depth is kept)."""
    ident = {
        "format": CACHE_FORMAT,
        "ckpt": checkpoint_digest(ckpt_dir),
        "seed": int(seed),
        "protocol": protocol.as_dict(),
        "depth": bool(depth),
    }
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()


# ------------------------------------------------------------------------------------------ replays


class Replayer:
    """Runs replays, keeping the last policy and rendering env so the next replay starts at once
    (loading a policy and an env's first render cost seconds each)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._source: tuple[tuple, Any] | None = None
        self._env: tuple[tuple, Any] | None = None

    def run(
        self, ckpt_dir: str | os.PathLike, seed: int, protocol: Protocol, depth: bool = False
    ) -> EpisodeRecord:
        """The episode `seed` of `ckpt_dir` under `protocol`, with every camera's frames, the predicted chunks
        and, for GauDP, the reconstructed field and the dispatched grids (depth too when asked)."""
        import torch

        from gaudp.evaluate.robustness import make_perturbation
        from gaudp.evaluate.rollout import RolloutConfig, rollout

        with self._lock:
            source, env = self._get_source(Path(ckpt_dir), protocol), self._get_env(protocol)
            threads = torch.get_num_threads()
            torch.set_num_threads(protocol.threads)
            try:
                cfg = RolloutConfig(
                    max_steps=protocol.max_steps,
                    record_frames=True,
                    record_depth=depth,
                    success_check=protocol.success_check,
                )
                return rollout(env, source, int(seed), cfg, make_perturbation(protocol.robustness))
            finally:
                torch.set_num_threads(threads)

    def _get_source(self, ckpt_dir: Path, p: Protocol):
        from gaudp.evaluate.policy_source import build_source

        # by the files' digest, not the path alone: a checkpoint rewritten in place (a new export) loads anew
        key = (checkpoint_digest(ckpt_dir), p.task, p.device, p.inference_steps, p.recon_dtype)
        if self._source is None or self._source[0] != key:
            self._source = None  # let the previous policy go before the next one loads
            self._source = (
                key,
                build_source(
                    {
                        "source": "policy",
                        "task": p.task,
                        "ckpt": str(ckpt_dir),
                        "recon": None,
                        "device": p.device,
                        "record_gaussians": True,
                        "inference_steps": p.inference_steps,
                        "recon_dtype": p.recon_dtype,
                    }
                ),
            )
        return self._source[1]

    def _get_env(self, p: Protocol):
        from gaudp.sim import make_env

        key = (p.task, p.profile, p.robustness)
        if self._env is None or self._env[0] != key:
            if self._env is not None:
                self._env[1].close()
            self._env = None
            self._env = (key, make_env(p.task, profile=p.profile, render=True))
        return self._env[1]


@dataclass
class Replay:
    """A replayed episode and where it came from."""

    record: EpisodeRecord
    path: Path  # its cache file
    cached: bool  # loaded from the cache (nothing simulated)
    seconds: float


class ReplayCache:
    """Replays filed on disk under `folder`/<task>/seed<S>_<key>.npz.

    save(record, path) and load(path) -> EpisodeRecord are the caller's record format; a cache file that
    `load` reports as corrupt is replayed again and overwritten.
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        save: Callable[[EpisodeRecord, Path], Any],
        load: Callable[[Path], EpisodeRecord],
        replayer: Replayer | None = None,
    ) -> None:
        self.folder = Path(folder)
        self._save, self._load = save, load
        self.replayer = replayer or Replayer()

    def path_for(
        self, ckpt_dir: str | os.PathLike, seed: int, protocol: Protocol, depth: bool = False
    ) -> Path:
        key = replay_key(ckpt_dir, seed, protocol, depth)
        return self.folder / protocol.task / f"seed{int(seed)}_{key[:20]}.npz"

    def get(
        self,
        ckpt_dir: str | os.PathLike,
        seed: int,
        protocol: Protocol,
        depth: bool = False,
        finish: Callable[[EpisodeRecord], None] | None = None,
    ) -> Replay:
        """The cached replay, else a new one (finish(record) runs on a new one before it is saved)."""
        t0 = time.perf_counter()
        path = self.path_for(ckpt_dir, seed, protocol, depth)
        if path.is_file():
            try:
                return Replay(self._load(path), path, True, time.perf_counter() - t0)
            except CorruptArtifactError:
                pass  # a torn or outdated file: replay it again
        record = self.replayer.run(ckpt_dir, seed, protocol, depth)
        record.meta["replay"] = {
            "ckpt": str(Path(ckpt_dir).resolve()),
            "seed": int(seed),
            "protocol": protocol.as_dict(),
            "depth": bool(depth),
        }
        if finish is not None:
            finish(record)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._save(record, path)
        return Replay(record, path, False, time.perf_counter() - t0)
