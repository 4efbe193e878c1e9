"""`gaudp-workbench train`: train DP, GauDP (or an ablation), DP3 or a Dense Policy on an episode store."""

from __future__ import annotations

from pathlib import Path

import typer

from gaudp.variants import ablation_help
from workbench.options import Device, Policy, Preset, Progress, Seed, Task


def train_cmd(
    policy: Policy,
    task: Task,
    data: Path = typer.Option(..., "--data", help="episode store directory (gaudp-workbench collect)"),
    ablation: str = typer.Option(
        "none",
        "--ablation",
        help=ablation_help() + " (what each is: `gaudp-workbench variants`)",
    ),
    recon: Path = typer.Option(None, "--recon", help="reconstructor checkpoint (GauDP)"),
    preset: Preset = "cpu",
    device: Device = "auto",
    out: Path = typer.Option(
        None, "--out", help="run directory (default runs/policy/<task>_<policy>_<preset>)"
    ),
    seed: Seed = 0,
    steps: int = typer.Option(None, "--steps", help="override the preset's number of optimiser steps"),
    batch_size: int = typer.Option(None, "--batch-size", help="per-process batch size override"),
    lr: float = typer.Option(None, "--lr", help="override the preset's peak learning rate"),
    warmup_steps: int = typer.Option(None, "--warmup-steps", help="override the preset's warm-up steps"),
    resume: bool = typer.Option(True, "--resume/--no-resume", help="continue from the run dir's checkpoint"),
    progress: Progress = True,
    set_: list[str] = typer.Option(
        [],
        "--set",
        help="KEY=VALUE config override (repeat): policy fields such as fusion_hidden=64 or "
        "unet.down_dims=[96,128,256] (the preset still widens level 0 for 3 and 4 arms), training fields as "
        "train.weight_decay=0; recorded in the run",
    ),
) -> None:
    """Train a policy (diffusion or dense); multi-GPU: `torchrun --nproc-per-node N -m workbench.cli train ...`."""
    from gaudp.config import parse_overrides
    from gaudp.policy.run import train_from_store

    overrides = parse_overrides(set_)

    res = train_from_store(
        policy,
        task,
        data,
        ablation=ablation,
        recon=recon,
        preset_name=preset,
        device=device,
        out=out,
        seed=seed,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        warmup_steps=warmup_steps,
        resume=resume,
        progress=progress,
        overrides=overrides,
    )
    if not res.metrics:  # nothing ran: the run had reached its last step
        typer.echo(f"{policy} is already trained to step {res.step}; checkpoint {res.checkpoint}")
    else:
        typer.echo(
            f"trained {policy} to step {res.step}, loss {res.last_loss:.4f}; checkpoint {res.checkpoint}"
        )


def variants_cmd() -> None:
    """Every policy variant: the inputs it reads, the frame of its Gaussians, how it fuses them."""
    from gaudp.variants import variant_table_markdown

    typer.echo(variant_table_markdown())


def params_cmd(
    preset: list[str] = typer.Option(["paper", "cpu"], "--preset", help="presets to count (repeat)"),
) -> None:
    """Parameter counts of DP, GauDP (policy and full) and LargeDP for 2 / 3 / 4 arms, beside the paper's."""
    from gaudp.config import PRESET_NAMES
    from gaudp.errors import BadInputError
    from gaudp.evaluate.cost_tables import parameter_table_markdown

    for p in preset:
        if p not in PRESET_NAMES:
            raise BadInputError(f"{p!r} is not one of {', '.join(PRESET_NAMES)}", field="preset")
    typer.echo(parameter_table_markdown(tuple(preset)))
