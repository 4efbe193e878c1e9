"""`gaudp-workbench collect` and `gaudp-workbench dataset info`: a thin layer over gaudp.experts / gaudp.data."""

from __future__ import annotations

from pathlib import Path

import typer

from gaudp.choices import RENDER_PROFILES, listed
from workbench.errors import fail
from workbench.options import Task

dataset_app = typer.Typer(help="Inspect episode stores written by `collect`.", no_args_is_help=True)


def collect(
    task: Task,
    episodes: int = typer.Option(..., "--episodes", help="successful episodes the store should hold"),
    out: Path = typer.Option(..., "--out", help="episode store directory (created, or resumed if it exists)"),
    profile: str = typer.Option("fast", "--profile", help=f"render profile: {listed(RENDER_PROFILES)}"),
    workers: int = typer.Option(1, "--workers", help="worker processes on disjoint seed shards"),
    seed_start: int = typer.Option(
        0, "--seed-start", help="first seed; seeds run seed_start, seed_start+1, ..."
    ),
    one_pass: bool = typer.Option(
        False,
        "--one-pass",
        help="render while planning instead of re-rendering saved states of successful episodes afterwards",
    ),
    max_seeds: int = typer.Option(None, "--max-seeds", help="give up after this many seeds (default 2N+20)"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Run the expert on seeds until --out holds --episodes successes; interrupt and rerun to resume."""
    from gaudp.experts.collect import CollectConfig
    from gaudp.experts.collect import collect as run

    cfg = CollectConfig(
        task=task,
        episodes=episodes,
        profile=profile,
        workers=workers,
        seed_start=seed_start,
        two_pass=not one_pass,
        max_seeds=max_seeds,
    )
    rep = run(cfg, out, progress=not quiet)
    typer.echo(
        f"{rep.path}: {rep.stored}/{episodes} episodes stored ({rep.new} new), "
        f"{rep.failed_new} failed expert seeds this run ({rep.failed_total} in total, not stored), "
        f"{rep.seconds:.1f} s"
    )
    if rep.exhausted:
        fail(
            f"--max-seeds: seed budget ran out with {rep.stored}/{episodes} episodes; raise --max-seeds or "
            f"--seed-start and rerun",
            code=1,
        )


@dataset_app.command("info")
def info(
    path: Path = typer.Argument(..., help="episode store directory"),
    verify: bool = typer.Option(False, "--verify", help="decode every chunk and check its checksum"),
) -> None:
    """Episodes, steps, success counts, cameras and resolutions of an episode store."""
    from gaudp.data.store import EpisodeStore

    store = EpisodeStore.open(path)
    store.verify_layout()
    if verify:
        store.verify()
    s = store.summary()
    lengths = s["length_min_mean_max"]
    typer.echo(f"store     {s['path']} (format v{s['format_version']})")
    typer.echo(f"task      {s['task']}  profile {s['profile']}  arms {s['arms']}")
    typer.echo(
        f"episodes  {s['episodes']}  steps {s['steps']}  success {s['success']}/{s['episodes']}  "
        f"failed expert seeds (not stored) {s['failed_expert_seeds']}"
    )
    if lengths:
        typer.echo(f"length    min {lengths[0]}  mean {lengths[1]:.1f}  max {lengths[2]}")
    typer.echo("cameras   " + ", ".join(f"{k} {v}" for k, v in s["cameras"].items()))
    typer.echo("agent cameras (policy inputs, agent order): " + ", ".join(s["agent_cameras"]))
    if verify:
        typer.echo("verify    every chunk decoded, checksums ok")
