"""Where a job's files live in a work directory (W/jobs/<id>.json done marker, W/jobs/<id>.lock, W/logs/<id>.log)
and the exclusive lock that keeps two runners on one work directory from running the same job at once."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path


def _job_file(workdir: Path, folder: str, job_id: str, suffix: str) -> Path:
    """A job's file: its id with "/" spelled "__", so every job's files sit flat in one folder."""
    return workdir / folder / (job_id.replace("/", "__") + suffix)


def marker_path(workdir: Path, job_id: str) -> Path:
    return _job_file(workdir, "jobs", job_id, ".json")


def lock_path(workdir: Path, job_id: str) -> Path:
    return _job_file(workdir, "jobs", job_id, ".lock")


def try_lock(path: Path) -> int | None:
    """An exclusive lock on `path`, held until the returned fd is closed or this process dies; None when
    another process (or another open of the file) holds it. Children do not inherit it (close_fds)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def log_path(workdir: Path, job_id: str) -> Path:
    return _job_file(workdir, "logs", job_id, ".log")
