"""`gaudp-workbench reproduce PLAN`: run an experiment plan (plans/*.toml) to its committed result files."""

from __future__ import annotations

import fnmatch
import time
from pathlib import Path

import typer

from gaudp.experiments.engines import ENGINES


def _fmt_s(s: float) -> str:
    s = int(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _progress_note(state) -> str:
    """'step 1,200/8,000, 41m10s left' for a running training, 'episode 37/100, 12 successes, ...' for an eval."""
    from gaudp.experiments.progress import job_progress

    pr = job_progress(state.job, since=state.started)
    unit = "step" if state.job.stage == "train" else "episode"
    return f"{pr.note(unit)}, {_fmt_s(pr.left_s)} left" if pr else ""


def _running_notes(runner) -> list[tuple[str, str]]:
    return [
        (jid, n) for jid, s in runner.states.items() if s.status == "running" and (n := _progress_note(s))
    ]


def _table(runner):
    """The live view: one row per job, its status, wall time and the cell's result once evaluated."""
    from rich.table import Table

    counts = {k: 0 for k in ("done", "running", "elsewhere", "queued", "failed", "blocked")}
    for s in runner.states.values():
        counts[s.status] = counts.get(s.status, 0) + 1
    title = (
        f"{runner.plan.name}: {counts['done']} done, {counts['running']} running, {counts['queued']} queued"
        + (f", {counts['elsewhere']} running in another runner" if counts["elsewhere"] else "")
        + (f", {counts['failed']} failed, {counts['blocked']} blocked" if counts["failed"] else "")
        + f"  ETA {_fmt_s(runner.eta_s())} on {runner.slots} slot(s){_pace_note(runner)}"
    )
    t = Table(title=title, expand=False)
    for col in ("job", "status", "wall", "note"):
        t.add_column(col)
    order = {"running": 0, "elsewhere": 1, "failed": 2, "queued": 3, "blocked": 4, "done": 5}
    for s in sorted(runner.states.values(), key=lambda s: order.get(s.status, 5))[:40]:
        wall = time.time() - s.started if s.status == "running" else s.wall_s
        note = ""
        if s.status == "done" and s.job.stage == "eval":
            res = (
                runner.results / s.job.task / Path(s.job.out).name if s.published else Path(s.job.out)
            ) / "results.json"
            if res.exists():
                import json

                try:
                    r = json.loads(res.read_text())
                    note = f"{r['successes']}/{r['episodes']}" + (" (committed)" if s.published else "")
                except (OSError, ValueError, KeyError, TypeError):  # the view never stops the runner
                    note = f"{res} unreadable"

        elif s.status == "done" and s.published:
            note = "in place"
        elif s.status == "failed":
            note = "see " + str(runner.workdir / "logs")
        elif s.status == "running":
            note = _progress_note(s)
        elif s.status == "elsewhere":
            note = "another runner on this work directory holds it; waiting for it"
        t.add_row(s.job.id, s.status, _fmt_s(wall) if wall else "", note)
    return t


def _pace_note(runner) -> str:
    """Where this machine runs its trainings off the ledgers' pace by more than a tenth, by how much."""
    pace = runner.pace()
    return f" (trainings here at {pace:.2f}x the ledgers' time)" if abs(pace - 1.0) > 0.1 else ""


def reproduce_cmd(
    plan: Path = typer.Argument(..., help="plan file, e.g. plans/cpu-main.toml"),
    workdir: Path = typer.Option(
        None,
        "--workdir",
        help="stores, runs and evals (default runs/experiments/<plan>, or the plan's `shares`)",
    ),
    results: Path = typer.Option(Path("results"), "--results", help="where result files go (committed)"),
    jobs: int = typer.Option(
        None, "--jobs", help="jobs at once (default: the machine's cores over --cores-per-job)"
    ),
    cores_per_job: int = typer.Option(
        1,
        "--cores-per-job",
        min=1,
        help="cores each job uses: torch threads for trainings and reconstructor finetunes, worker processes "
        "for evaluations (collections keep the plan's workers); for a job longer than the machine is held",
    ),
    engine: str = typer.Option("local", "--engine", help=" | ".join(ENGINES)),
    commit: bool = typer.Option(
        False, "--commit/--no-commit", help="git-commit each cell's results as it ends"
    ),
    only: list[str] = typer.Option(
        [],
        "--only",
        help="run only these job ids or globs (repeat), e.g. 'eval/*/gaudp*'; "
        "the jobs they wait for come along",
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="print the jobs and their commands, run nothing"),
    live: bool = typer.Option(True, "--live/--no-live", help="a live table (else one line per change)"),
) -> None:
    """Run a plan's cells (collect, reconstructor, train, eval, export); rerun to resume after any stop."""
    from gaudp.experiments.plan import load_plan
    from gaudp.experiments.runner import Runner

    p = load_plan(plan)
    wd = workdir or Path("runs") / "experiments" / p.workdir_name
    keep = (lambda j: any(fnmatch.fnmatchcase(j.id, o) for o in only)) if only else None
    runner = Runner(
        p, wd, results, jobs=jobs, engine=engine, commit=commit, only=keep, cores_per_job=cores_per_job
    )
    stray = [o for o in only if not any(fnmatch.fnmatchcase(jid, o) for jid in runner.all_jobs)]
    if stray:  # a misspelt selection would run nothing and report success
        from gaudp.errors import BadInputError

        raise BadInputError(
            f"{', '.join(map(repr, stray))} match no job of {p.path} (`--dry-run` lists them)", field="only"
        )
    if dry_run:
        for s in runner.states.values():
            deps = f"  (after {', '.join(s.job.deps)})" if s.job.deps else ""
            state = "committed" if s.published else s.status
            est = f"  ~{_fmt_s(runner.estimates.todo_s(s.job))}" if s.status != "done" else ""
            typer.echo(f"[{state}] {s.job.id}{deps}{est}\n    gaudp-workbench {' '.join(s.job.argv)}")
        typer.echo(
            f"ETA {_fmt_s(runner.eta_s())} on {runner.slots} slot(s) "
            "(estimates: the committed ledgers' most alike jobs, their core-hours over the cores each job holds, "
            "less what a job kept from an earlier attempt)"
        )
        return
    report = _run(runner, live)
    if report.stopped:  # Ctrl-C or SIGTERM
        from gaudp.training.interrupt import INTERRUPTED_EXIT

        typer.echo(
            f"stopped: {report.stopped} after {len(report.done)} job(s) finished; the running jobs were given "
            "SIGTERM (a training writes a checkpoint of the step it is on); rerun the same command to resume",
            err=True,
        )
        raise typer.Exit(INTERRUPTED_EXIT)
    typer.echo(
        f"{len(report.done)} job(s) finished, {len(report.skipped)} already done, {len(report.failed)} failed"
    )
    if report.failed:
        typer.echo(f"error: failed: {', '.join(report.failed)}; logs in {wd / 'logs'}", err=True)
        raise typer.Exit(1)


def _run(runner, live: bool):
    """Run the plan with a live table (`live`) or a status line per change and every 10 minutes."""
    if live:
        from rich.live import Live

        with Live(_table(runner), refresh_per_second=1) as view:
            report = runner.run(on_change=lambda r: view.update(_table(r)))
            view.update(_table(runner))
        return report

    def line(r):
        c = {
            k: sum(s.status == k for s in r.states.values())
            for k in ("done", "running", "elsewhere", "queued", "failed")
        }
        typer.echo(
            time.strftime("%H:%M:%S ")
            + f"{c['done']} done, {c['running']} running, {c['queued']} queued, {c['failed']} failed"
            + (f", {c['elsewhere']} in another runner" if c["elsewhere"] else "")
            + f"; ETA {_fmt_s(r.eta_s())}{_pace_note(r)}"
            + "".join(f"; {jid}: {note}" for jid, note in _running_notes(r))
        )

    return runner.run(on_change=line, heartbeat_s=600.0)
