"""Where a plan's jobs run: the embedded local engine (a child process per job on this machine) or a cluster
through submitit (SLURM, or submitit's own local executor). Both run the same gaudp-workbench command with
the job's torch threads and report its exit code and CPU seconds; the runner keeps the plan, markers and
ledger whichever engine runs the jobs."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from gaudp.errors import BadInputError
from gaudp.experiments.jobs import Job
from gaudp.io import die_with_parent

STOP_GRACE_S = 60.0  # a step and a checkpoint of the largest `cpu` policy take a few seconds
CLI_MODULE = "workbench.cli"  # the gaudp-workbench command's module (pyproject.toml [project.scripts])


def cli_command(argv: list[str]) -> list[str]:
    """The subprocess command for gaudp-workbench arguments: this interpreter running the CLI's module, so the
    same install runs it and a checkout on sys.path (a worktree run from its own folder) runs its own code,
    where the installed console script would run the install's. The library starts the command as a process;
    it never imports the UI."""
    return [sys.executable, "-m", CLI_MODULE, *argv]


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity: a SLURM allocation or taskset), not the host's."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # no affinity call on this platform
        return os.cpu_count() or 1


class LocalEngine:
    """The embedded default: one child process per job on this machine, with the job's torch threads."""

    name = "local"

    def start(self, job: Job, log: Path):
        log.parent.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "OMP_NUM_THREADS": str(job.threads), "MKL_NUM_THREADS": str(job.threads)}
        fh = open(log, "ab")
        fh.write(f"\n$ gaudp-workbench {' '.join(job.argv)}\n".encode())
        fh.flush()
        proc = subprocess.Popen(
            cli_command(job.argv),
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=env,
            preexec_fn=die_with_parent,
            start_new_session=False,
        )
        fh.close()
        return proc

    def poll(self, handle) -> tuple[int, float] | None:
        """None while running, else (exit code, CPU seconds of the child)."""
        pid, status, usage = os.wait4(handle.pid, os.WNOHANG)
        if pid == 0:
            return None
        handle.returncode = os.waitstatus_to_exitcode(status)
        return handle.returncode, usage.ru_utime + usage.ru_stime

    def stop(self, handles: list) -> None:
        """SIGTERM to every running job at once, so a training writes a checkpoint of the step it is on and
        exits (gaudp.training.interrupt); SIGKILL what still runs STOP_GRACE_S later."""
        live = [h for h in handles if h.returncode is None]
        for h in live:
            h.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        for h in live:
            try:
                h.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                h.kill()
                h.wait()


def _run_in_worker(argv: list[str], log: str, threads: int = 1) -> tuple[int, float]:
    """What a submitit worker executes: the job's command, its exit code and CPU seconds."""
    import resource

    Path(log).parent.mkdir(parents=True, exist_ok=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    with open(log, "ab") as fh:
        rc = subprocess.call(cli_command(argv), stdout=fh, stderr=subprocess.STDOUT, env=env)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return rc, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


class SubmititEngine:
    """Cells on a cluster through submitit (SLURM when `sbatch` is present, else its local executor): the
    same plan and markers, another engine's scheduler. `parameters` go to update_parameters (partition,
    timeout_min, cpus_per_task, ...)."""

    name = "submitit"

    def __init__(self, folder: Path, cluster: str | None = None, parameters: dict | None = None) -> None:
        try:
            import submitit
        except ImportError as e:
            raise BadInputError("submitit: the submitit package is not installed", field="engine") from e
        self.executor = submitit.AutoExecutor(folder=str(folder), cluster=cluster)
        self.executor.update_parameters(**{"timeout_min": 24 * 60, "cpus_per_task": 1, **(parameters or {})})

    def start(self, job: Job, log: Path):
        self.executor.update_parameters(cpus_per_task=job.cores)
        return self.executor.submit(_run_in_worker, job.argv, str(log), job.threads)

    def poll(self, handle) -> tuple[int, float] | None:
        if not handle.done():
            return None
        try:
            return handle.result()
        except Exception:  # the worker itself died: count it as a failed job, its log says why
            return 1, 0.0

    def stop(self, handles: list) -> None:
        for handle in handles:
            handle.cancel()


# engine name -> submitit's cluster (None: the local engine; "": submitit picks SLURM when sbatch is there)
ENGINES: dict[str, str | None] = {"local": None, "submitit": "", "submitit-local": "local", "slurm": "slurm"}


def make_engine(name: str, workdir: Path):
    if name not in ENGINES:
        raise BadInputError(f"{name!r} is not one of {', '.join(ENGINES)}", field="engine")
    if ENGINES[name] is None:
        return LocalEngine()
    return SubmititEngine(workdir / "submitit", ENGINES[name] or None)
