"""`gaudp-workbench eval` (closed-loop success over a seed range) and `gaudp-workbench results` (paper tables).

Glue only: the library (gaudp.evaluate) runs the episodes and returns EpisodeRecords; this layer is where
records of failures become files (record npz for `serve`, .rrd for Rerun), since gaudp/ never imports workbench/.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import typer

from gaudp.choices import EVAL_SOURCES, PERTURBATIONS, RECORD_MODES, listed
from gaudp.errors import BadInputError
from workbench.options import Device, InferenceSteps, Progress, Recon, ReconDtype, Task, Threads


def write_episode_files(record, stem: Path) -> list[str]:
    """EpisodeRecord -> STEM.npz (record_io, for `serve --record`) and STEM.rrd (Rerun). Picklable for workers."""
    from workbench.app.record_io import save_record
    from workbench.rerun_log import write_rrd

    stem.parent.mkdir(parents=True, exist_ok=True)
    npz = save_record(record, stem.with_suffix(".npz"))
    rrd = write_rrd(record, stem.with_suffix(".rrd"), gaussians_every=4, max_gaussians=50_000, depth=False)
    return [str(npz), str(rrd)]


def eval_cmd(
    task: Task,
    ckpt: Path = typer.Option(
        None, "--ckpt", help="policy checkpoint dir or run dir (gaudp-workbench train)"
    ),
    episodes: int = typer.Option(100, "--episodes", help="number of episodes (RoboFactory: 100)"),
    seed_start: int = typer.Option(1000, "--seed-start", help="first seed (RoboFactory: 1000)"),
    out: Path = typer.Option(..., "--out", help="eval output directory (resumed if it exists)"),
    workers: int = typer.Option(1, "--workers", help="separate processes over disjoint seeds"),
    record: str = typer.Option(
        "failures", "--record", help=f"{listed(RECORD_MODES)}: which episodes get .npz + .rrd"
    ),
    robustness: list[str] = typer.Option(None, "--robustness", help=f"{listed(PERTURBATIONS)} (repeat)"),
    device: Device = "auto",
    source: str = typer.Option("policy", "--source", help=listed(EVAL_SOURCES)),
    recon: Recon = None,
    max_steps: int = typer.Option(None, "--max-steps", help="step limit (default: the task's own)"),
    step_cap: float = typer.Option(
        None,
        "--step-cap",
        help="stop episodes at ceil(K x the longest training demo) where below the task's limit (needs the "
        "training store: --train-data or the checkpoint's recorded one)",
        metavar="K",
    ),
    profile: str = typer.Option(
        None, "--profile", help="render profile (default: the checkpoint's, else fast)"
    ),
    success_check: str = typer.Option(
        "step", "--success-check", help="step | chunk (RoboFactory checks per chunk)"
    ),
    inference_steps: InferenceSteps = None,
    train_data: Path = typer.Option(
        None, "--train-data", help="training store: seed-overlap warning, --step-cap"
    ),
    threads: Threads = 1,
    recon_dtype: ReconDtype = "auto",
    progress: Progress = True,
) -> None:
    """Evaluate a policy (or the expert / do-nothing baselines) in closed loop; writes results.json and .md."""
    from gaudp.evaluate.eval import EvalConfig, evaluate

    cfg = EvalConfig(
        task=task,
        episodes=episodes,
        seed_start=seed_start,
        workers=workers,
        record=record,
        robustness=tuple(robustness or ()),
        device=device,
        max_steps=max_steps,
        step_cap=step_cap,
        profile=profile,
        success_check=success_check,
        inference_steps=inference_steps,
        threads=threads,
        recon_dtype=recon_dtype,
    )
    with warnings.catch_warnings():  # the same notes come back in rep.warnings, printed once below
        warnings.simplefilter("ignore", UserWarning)
        rep = evaluate(
            cfg,
            out,
            source=source,
            ckpt=ckpt,
            recon=recon,
            record_writer=write_episode_files,
            train_data=train_data,
            progress=progress,
        )
    for note in rep.warnings:
        typer.echo(note, err=True)
    s = rep.summary
    lo, hi = s["wilson95"]
    typer.echo(
        f"{task}: {s['successes']}/{s['episodes']} = {100 * s['success_rate']:.1f}% "
        f"(95% Wilson [{100 * lo:.1f}, {100 * hi:.1f}]); {rep.new_episodes} new episodes; {out / 'results.md'}"
    )


def results_cmd(
    root: Path = typer.Argument(..., help="directory holding eval output dirs (searched for results.json)"),
    out: Path = typer.Option(
        None, "--out", help="where RESULTS.md and the plots go, replacing those there (default: DIR)"
    ),
    readme: list[Path] = typer.Option(
        None,
        "--readme",
        help="a markdown file (the README, a docs page) whose marked result tables and quoted values are "
        "rewritten from the result files (gaudp.evaluate.readme_tables); repeat it for several",
    ),
) -> None:
    """Paper tables (main, ablations, model size, efficiency, robustness) with our numbers beside the paper's,
    and a plot per table that has cells (results.png, ablations.png, efficiency.png, robustness.png)."""
    from gaudp.evaluate.tables import write_tables

    info = write_tables(root, out)
    typer.echo(info["text"])
    plots = [info[k] for k in ("plot", "ablation_plot", "efficiency_plot", "robustness_plot") if info.get(k)]
    typer.echo(f"{info['results']} result files; tables {info['markdown']}; plots {', '.join(plots)}")
    from gaudp.evaluate.readme_tables import sync_readme

    for page in readme or []:
        if not page.is_file():
            raise BadInputError(f"--readme {page}: not a file", field="readme")
    paired = {}  # each results folder's paired table, read once for every page
    for page in readme or []:
        names = sync_readme(page, paired)
        typer.echo(
            f"{page}: rewrote {', '.join(names)}" if names else f"{page}: no marked result table or value"
        )


def cell_cmd(
    task: Task,
    method: str = typer.Option(
        ...,
        "--method",
        help="the cell's variant (`gaudp-workbench variants`: gaudp/unify_coords) or row label",
    ),
    results: Path = typer.Option(
        None, "--results", help="a folder of evaluations (results/<plan>; default: the repository's results/)"
    ),
    plan: str = typer.Option(None, "--plan", help="the cell's plan, where its method has cells in several"),
    protocol: str = typer.Option(
        "", "--protocol", help="an eval protocol of the plan (default: its main one)"
    ),
    against: list[str] = typer.Option(
        None,
        "--against",
        help="also read the cell against this variant's cell on the same seeds (repeatable; default: dp)",
    ),
) -> None:
    """One cell of the result tables: its interval beside the paper's, the seeds it fails, steps to success,
    same-seed comparisons (exact McNemar), what its policy reads, its cost, and where its episodes replay."""
    from gaudp.evaluate.cell_card import cell_card, find_cell
    from gaudp.evaluate.cells import find_cells
    from workbench.commands.serve import default_results

    folder = results if results is not None else default_results()
    if folder is None or not folder.is_dir():
        raise BadInputError(f"--results {folder}: not a folder of evaluations", field="results")
    cells = find_cells(folder)
    cell = find_cell(cells, task, method, plan, protocol)
    typer.echo("\n".join(cell_card(cell, cells, ["dp"] if against is None else against)))


def _policy_on_store(ckpt, data, device, recon, recon_dtype, threads):
    """(store, policy) for the commands that run a policy on stored demos: the policy loaded the way eval
    loads it, for the store's task."""
    import torch

    from gaudp.data import EpisodeStore
    from gaudp.evaluate.policy_source import load_eval_policy

    torch.set_num_threads(threads)
    store = EpisodeStore.open(data)
    policy, _, _ = load_eval_policy(ckpt, store.spec.task, device, recon, recon_dtype)
    return store, policy


def open_loop_cmd(
    ckpt: Path = typer.Option(..., "--ckpt", help="policy checkpoint dir or run dir"),
    data: Path = typer.Option(..., "--data", help="an episode store: the training store or held-out demos"),
    episodes: list[int] = typer.Option(None, "--episode", help="episode index to use (repeat; default all)"),
    every: int = typer.Option(
        None, "--every", help="use every N-th window (default Ta: one per executed chunk)"
    ),
    inference_steps: InferenceSteps = None,
    recon: Recon = None,
    recon_dtype: ReconDtype = "auto",
    out: Path = typer.Option(None, "--out", help="also write the numbers as JSON here"),
    device: Device = "auto",
    threads: Threads = 1,
) -> None:
    """Open-loop action error on stored demos: fit (or generalisation) apart from closed-loop drift."""
    from gaudp.evaluate.open_loop import open_loop_error
    from gaudp.io import atomic_write_json

    store, policy = _policy_on_store(ckpt, data, device, recon, recon_dtype, threads)
    err = open_loop_error(
        policy, store, episodes=episodes or None, every=every, inference_steps=inference_steps
    )
    arms = ", ".join(f"{j:.4f}" for j in err.joint_rad_per_arm)
    typer.echo(
        f"{data}: {err.windows} windows of {len(err.episodes)} episodes; joint error {err.joint_rad:.4f} rad "
        f"(median {err.joint_rad_median:.4f}; per arm {arms}), gripper {err.gripper:.4f}"
    )
    if out is not None:
        atomic_write_json(out, err.to_dict())


def reliance_cmd(
    ckpt: Path = typer.Option(..., "--ckpt", help="policy checkpoint dir or run dir"),
    data: Path = typer.Option(..., "--data", help="an episode store of the policy's task (held-out demos)"),
    windows: int = typer.Option(16, "--windows", help="evenly spaced windows, each swapped with the next"),
    episodes: list[int] = typer.Option(None, "--episode", help="episode index to use (repeat; default all)"),
    inference_steps: InferenceSteps = None,
    recon: Recon = None,
    recon_dtype: ReconDtype = "auto",
    out: Path = typer.Option(None, "--out", help="also write the numbers as JSON here"),
    device: Device = "auto",
    threads: Threads = 1,
) -> None:
    """How far the actions move when one input (images, state, Gaussian grids, clouds) comes from another
    window, against two noise seeds: which inputs the policy reads."""
    from gaudp.evaluate.reliance import input_reliance
    from gaudp.io import atomic_write_json

    store, policy = _policy_on_store(ckpt, data, device, recon, recon_dtype, threads)
    r = input_reliance(
        policy, store, windows=windows, episodes=episodes or None, inference_steps=inference_steps
    )
    typer.echo(f"{data}: {r.windows} windows; mean joint change per arm (rad, median over windows)")
    typer.echo(f"  {'two noise seeds':<16} {r.noise_rad:.4f}")
    for name, rad in r.inputs_rad.items():
        ratio = r.ratio[name]
        typer.echo(f"  {name:<16} {rad:.4f}" + (f"  ({ratio:.2f}x the noise)" if ratio is not None else ""))
    if out is not None:
        atomic_write_json(out, r.to_dict())
