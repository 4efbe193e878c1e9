"""`gaudp-workbench tasks` and `gaudp-workbench render`: a thin layer over gaudp.sim."""

from __future__ import annotations

from pathlib import Path

import typer

from gaudp.choices import PERTURBATIONS, RENDER_PROFILES, SIM_BACKENDS, listed
from workbench.options import Seed, Task


def tasks() -> None:
    """List the six RoboFactory tasks: arms, episode limit, sim/control frequency, cameras."""
    from gaudp.sim import TASKS

    header = f"{'task':<25} {'arms':>4} {'max steps':>9} {'sim Hz':>6} {'ctrl Hz':>7}  cameras"
    typer.echo(header)
    typer.echo("-" * len(header))
    for spec in TASKS.values():
        typer.echo(
            f"{spec.id:<25} {spec.num_arms:>4} {spec.max_episode_steps:>9} {spec.sim_freq:>6} "
            f"{spec.control_freq:>7}  {len(spec.camera_names)}: {', '.join(spec.camera_names)}"
        )


def render(
    task: Task,
    seed: Seed = 0,
    profile: str = typer.Option("fast", "--profile", help=f"render profile: {listed(RENDER_PROFILES)}"),
    out: Path = typer.Option(Path("renders"), "--out", help="output directory"),
    width: int = typer.Option(None, "--width", help="override the profile's image width"),
    height: int = typer.Option(None, "--height", help="override the profile's image height"),
    sim_backend: str = typer.Option("cpu", "--sim-backend", help=listed(SIM_BACKENDS)),
    robustness: list[str] = typer.Option(
        None,
        "--robustness",
        help=f"{listed(PERTURBATIONS)} (repeat): the scene as eval perturbs it",
    ),
) -> None:
    """Reset --task with --seed and write every camera's RGB, depth (16-bit mm) and a depth preview as PNGs."""
    from gaudp.evaluate.robustness import make_perturbation
    from gaudp.sim.render import render_task

    perturb = make_perturbation(tuple(robustness or ()))
    paths = render_task(
        task, seed, out, profile=profile, sim_backend=sim_backend, width=width, height=height, perturb=perturb
    )
    typer.echo(f"wrote {len(paths)} files to {paths[0].parent}")
    for p in paths:
        typer.echo(f"  {p}")
