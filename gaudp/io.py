"""Atomic file writes: a reader sees the old file or the new one, never a half-written one."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temp path next to `path`; on success fsync and rename it over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the mode a plain open() would
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def stale_temp_files(path: str | os.PathLike) -> list[Path]:
    """The temp files `atomic_path(path)` left behind when its process was killed mid-write."""
    path = Path(path)
    return list(path.parent.glob(f".{path.name}.*.tmp"))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_copy(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Copy `src` over `dst` so that a kill mid-copy leaves the old `dst` (or none), never a torn one."""
    import shutil

    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _fsync_dir(d: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def package_versions() -> dict[str, str]:
    """Versions recorded in every checkpoint and store (reliability: artefacts carry versions)."""
    from importlib import metadata

    out = {}
    for name in ("gaudp-workbench", "torch", "numpy", "mani-skill", "sapien", "zarr"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def die_with_parent() -> None:
    """Linux: this process gets SIGKILL when its parent dies, so a killed coordinator (an eval, the experiment
    runner) leaves no writer behind to race the rerun. Call it in the child (e.g. as a preexec_fn)."""
    import ctypes
    import signal

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def checkout_relative(path: str | os.PathLike) -> str:
    """`path` relative to the git checkout that holds it (its nearest parent with a `.git`), else absolute.

    Two checkouts of one repository (a clone, a worktree) name their shipped files alike this way, so a
    record of "which checkpoint" survives moving the repository.
    """
    p = Path(path).resolve()
    for parent in p.parents:
        if (parent / ".git").exists():
            return p.relative_to(parent).as_posix()
    return str(p)


def relative_to_root(path: str | os.PathLike, root: str | os.PathLike | None) -> str:
    """`path` relative to `root` where it lies inside it (both resolved), else `path` as given: how records and
    tables name a file of the repository they belong to, and leave any other as it was written."""
    if root is None:
        return str(path)
    p, r = Path(path).resolve(), Path(root).resolve()
    return p.relative_to(r).as_posix() if p.is_relative_to(r) else str(path)
