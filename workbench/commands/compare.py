"""`gaudp-workbench compare`: two reconstructors on the same held-out episodes (reference, global and novel views)."""

from __future__ import annotations

from pathlib import Path

import typer

from workbench.options import Device, Seed


def compare_cmd(
    a: Path = typer.Option(..., "--a", help="checkpoint A (e.g. pretrained)"),
    b: Path = typer.Option(
        ..., "--b", help="checkpoint B (e.g. finetuned); episodes either trained on are skipped"
    ),
    data: Path = typer.Option(..., "--data", help="episode store"),
    out: Path = typer.Option(Path("runs/recon/compare"), "--out"),
    frames: int = typer.Option(4, "--frames", help="frames per held-out episode"),
    max_episodes: int = typer.Option(None, "--max-episodes"),
    images: int = typer.Option(4, "--images", help="side-by-side images to write"),
    lpips_weights: Path = typer.Option(
        None,
        "--lpips-weights",
        help="LPIPS backbone weights (torchvision VGG16/AlexNet or lpips state dict); "
        "default: torch hub's cache, else LPIPS is reported unavailable",
    ),
    train_data: Path = typer.Option(
        None,
        "--train-data",
        help="the store an old checkpoint names its training episodes by index in, if moved",
    ),
    novel_view: bool = typer.Option(
        True,
        "--novel-view/--no-novel-view",
        help="replay held-out episodes to render a camera no training used",
    ),
    device: Device = "auto",
    seed: Seed = 0,
) -> None:
    """Reconstruct held-out episodes (seeds neither model trained on) from every agent camera; PSNR / SSIM /
    LPIPS / depth on the reference views, the global camera and a novel camera, reported apart."""
    from gaudp.recon.compare import compare, format_table

    result = compare(
        a,
        b,
        data,
        out,
        frames_per_episode=frames,
        max_episodes=max_episodes,
        device=device,
        seed=seed,
        images=images,
        lpips_weights=lpips_weights,
        train_data=train_data,
        novel_view=novel_view,
    )
    typer.echo(format_table(result))
    typer.echo(f"images and compare.json in {out}")
