"""`gaudp-workbench train-recon scenes|pretrain|finetune|slim|curves`: glue over gaudp.recon's training."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import typer

from gaudp.choices import OTHER_VIEW_MODES, SCALE_CAPS, listed
from gaudp.errors import BadInputError
from workbench.options import Device, Preset, Progress, Seed, Threads


def _threads(n: int | None) -> None:
    if n:
        import torch

        torch.set_num_threads(n)


def _same_stores_on_resume(out: Path, tasks: list[str]) -> None:
    """A finetune resumes on the tasks it started with (its batches draw a task by index)."""
    run = out / "run.json"
    if not run.is_file():
        return
    try:
        was = json.loads(run.read_text()).get("tasks")
    except ValueError:
        return  # the trainer reports an unreadable run
    if was is not None and was != tasks:
        raise BadInputError(
            f"{out}: this finetune started on {', '.join(was)}, not {', '.join(tasks)}; use a new --out",
            field="data",
        )


def _train_cfg(preset_name: str, stage: str, recipe: str | None, out: Path, **overrides):
    """The preset's TrainConfig under `recipe` (default: the run's own when `out` holds one, else paper),
    then the flags given."""
    from gaudp.config import preset
    from gaudp.recon.train import TrainConfig, recipe_overrides, run_recipe

    if recipe is None:
        recipe = run_recipe(out) or "paper"
    cfg = preset(TrainConfig, preset_name)
    kw = {**recipe_overrides(recipe, stage), **{k: v for k, v in overrides.items() if v is not None}}
    return dataclasses.replace(cfg, stage=stage, recipe=recipe, **kw)


RECIPE_HELP = (
    "paper: RGB losses only at pretrain, L_rgb + alpha * L_depth at finetune (GauDP eq. 4) | "
    "supervised: adds depth at pretrain and a pose loss at both (the shipped models'); "
    "default: a resumed run's own, else paper"
)
LPIPS_HELP = "LPIPS backbone weights for the lpips term (default: torch hub's cache, else the term is off)"


app = typer.Typer(
    help="Train the pose-free reconstructor: procedural scenes, pretraining, finetuning.",
    no_args_is_help=True,
)


@app.command("scenes")
def scenes(
    out: Path = typer.Option(..., "--out", help="scene dataset directory (resumable)"),
    preset: Preset = "cpu",
    num_scenes: int = typer.Option(None, "--num-scenes", help="override the preset's scene count"),
    seed: Seed = 0,
    progress: Progress = True,
) -> None:
    """Render (or finish rendering) the procedural multi-view SAPIEN pretraining scenes."""
    from gaudp.recon.scenes import generate_scenes

    cfg = _scene_cfg(preset, num_scenes)
    generate_scenes(out, cfg, seed=seed, progress=progress)
    typer.echo(f"scenes: {cfg.num_scenes} in {out}")


@app.command("pretrain")
def pretrain(
    scenes: Path = typer.Option(
        ..., "--scenes", help="scene dataset dir; rendered first if missing/incomplete"
    ),
    out: Path = typer.Option(Path("runs/recon/pretrain"), "--out", help="run directory (resumes if present)"),
    preset: Preset = "cpu",
    num_scenes: int = typer.Option(None, "--num-scenes"),
    steps: int = typer.Option(None, "--steps"),
    batch_size: int = typer.Option(None, "--batch-size"),
    lr: float = typer.Option(None, "--lr"),
    alpha_depth: float = typer.Option(None, "--alpha-depth", help="weight of the L1 depth loss (metres)"),
    pose_weight: float = typer.Option(None, "--pose-weight", help="weight of the relative-pose loss"),
    ssim_weight: float = typer.Option(
        None, "--ssim-weight", help="weight of (1 - SSIM) on rendered views; stands in for LPIPS when absent"
    ),
    ckpt_every: int = typer.Option(None, "--ckpt-every"),
    recipe: str = typer.Option(None, "--recipe", help=RECIPE_HELP),
    other_views: str = typer.Option(
        None,
        "--other-views",
        help=f"{listed(OTHER_VIEW_MODES)}; default pose_depth",
    ),
    lpips_weights: Path = typer.Option(None, "--lpips-weights", help=LPIPS_HELP),
    device: Device = "auto",
    seed: Seed = 0,
    threads: Threads = None,
    progress: Progress = True,
) -> None:
    """Pretrain on procedural scenes (photometric MSE on context + held-out views; supervised: + depth, + pose)."""
    from gaudp.config import preset as get_preset
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.data import SceneBatches
    from gaudp.recon.scenes import SceneDataset, generate_scenes
    from gaudp.recon.train import train

    if other_views is not None and other_views not in OTHER_VIEW_MODES:
        raise BadInputError(
            f"expected one of {', '.join(OTHER_VIEW_MODES)}, got {other_views!r}", field="other_views"
        )
    _threads(threads)
    tcfg = _train_cfg(
        preset,
        "pretrain",
        recipe,
        out,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        alpha_depth=alpha_depth,
        pose_weight=pose_weight,
        ssim_weight=ssim_weight,
        ckpt_every=ckpt_every,
        seed=seed,
    )
    generate_scenes(scenes, _scene_cfg(preset, num_scenes), seed=seed, progress=progress)
    mcfg = get_preset(ReconConfig, preset)
    if other_views is not None:
        mcfg = dataclasses.replace(mcfg, other_views=other_views)
    summary = train(
        out,
        tcfg,
        SceneBatches(SceneDataset(scenes), mcfg),
        model_cfg=mcfg,
        device=device,
        progress=progress,
        extra_meta={"scenes": str(scenes), "trained_seeds": {}, "trained_unresolved": []},
        lpips_weights=lpips_weights,
    )
    typer.echo(json.dumps(summary, indent=2))


@app.command("finetune")
def finetune(
    init: Path = typer.Option(
        ..., "--init", help="pretrained checkpoint (e.g. runs/recon/pretrain/final.ckpt)"
    ),
    data: list[Path] = typer.Option(
        ...,
        "--data",
        help="episode store (gaudp-workbench collect); repeat for one joint finetune over tasks",
    ),
    out: Path = typer.Option(Path("runs/recon/finetune"), "--out", help="run directory (resumes if present)"),
    preset: Preset = "cpu",
    steps: int = typer.Option(None, "--steps"),
    batch_size: int = typer.Option(None, "--batch-size"),
    lr: float = typer.Option(None, "--lr"),
    alpha_depth: float = typer.Option(None, "--alpha-depth", help="alpha in L = L_rgb + alpha * L_depth"),
    pose_weight: float = typer.Option(None, "--pose-weight"),
    ssim_weight: float = typer.Option(
        None, "--ssim-weight", help="weight of (1 - SSIM) on rendered views; stands in for LPIPS when absent"
    ),
    aniso_weight: float = typer.Option(
        None,
        "--aniso-weight",
        help="weight of the penalty on Gaussians longer than --aniso-ratio x their width",
    ),
    aniso_ratio: float = typer.Option(
        None, "--aniso-ratio", help="longest / shortest scale allowed unpenalised"
    ),
    val_ratio: float = typer.Option(None, "--val-ratio", help="share of episodes held out for compare"),
    frame_stride: int = typer.Option(None, "--frame-stride", help="use every k-th step of each episode"),
    ckpt_every: int = typer.Option(None, "--ckpt-every"),
    scale_cap: str = typer.Option(
        None,
        "--scale-cap",
        help=f"{listed(SCALE_CAPS)}: how max_scale bounds Gaussian scales (default: the init's)",
    ),
    recipe: str = typer.Option(None, "--recipe", help=RECIPE_HELP),
    lpips_weights: Path = typer.Option(None, "--lpips-weights", help=LPIPS_HELP),
    device: Device = "auto",
    seed: Seed = 0,
    threads: Threads = None,
    progress: Progress = True,
) -> None:
    """Finetune on task episodes with L = L_rgb + alpha * L_depth, rendering the agent views and the global
    view. Several --data stores (one per task) make one joint model; each batch comes from one task."""
    from gaudp.data.sampler import split_episodes
    from gaudp.data.store import EpisodeStore
    from gaudp.recon.checkpoint import load_checkpoint
    from gaudp.recon.data import EpisodeBatches, TaskMixture
    from gaudp.recon.heldout import run_lineage
    from gaudp.recon.train import train

    if scale_cap is not None and scale_cap not in SCALE_CAPS:  # before episodes are loaded, not after
        raise BadInputError(f"--scale-cap: expected one of {', '.join(SCALE_CAPS)}, got {scale_cap!r}")
    _threads(threads)
    tcfg = _train_cfg(
        preset,
        "finetune",
        recipe,
        out,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        alpha_depth=alpha_depth,
        pose_weight=pose_weight,
        ssim_weight=ssim_weight,
        aniso_weight=aniso_weight,
        aniso_ratio=aniso_ratio,
        val_ratio=val_ratio,
        frame_stride=frame_stride,
        ckpt_every=ckpt_every,
        seed=seed,
    )
    opened = [(EpisodeStore.open(d), d) for d in data]
    tasks = [s.spec.task for s, _ in opened]
    if len(set(tasks)) < len(tasks):
        twice = sorted({t for t in tasks if tasks.count(t) > 1})
        raise BadInputError(f"--data: more than one store of {', '.join(twice)}; give each task once")
    opened.sort(key=lambda sd: sd[0].spec.task)  # the task a batch draws is by index: fix the order
    stores, data = [s for s, _ in opened], [d for _, d in opened]
    tasks = [s.spec.task for s in stores]
    _same_stores_on_resume(out, tasks)
    splits = [split_episodes(len(s), val_ratio=tcfg.val_ratio, seed=tcfg.seed) for s in stores]
    loaded = load_checkpoint(init)
    mcfg = loaded.model.cfg
    sources = [
        EpisodeBatches(s, tr, mcfg, frame_stride=tcfg.frame_stride, progress=progress)
        for s, (tr, _) in zip(stores, splits, strict=True)
    ]
    seeds = run_lineage(
        loaded.meta,
        str(init),
        {s.spec.task: [s.episodes[e]["seed"] for e in tr] for s, (tr, _) in zip(stores, splits, strict=True)},
    )
    if len(stores) == 1:
        batches, (train_eps, val_eps) = sources[0], splits[0]
        where = {"data": str(data[0]), "train_episodes": train_eps, "heldout_episodes": val_eps}
    else:  # per task, keyed by task: the episode indices are into that task's store
        batches = TaskMixture(sources)
        where = {
            "data": {t: str(d) for t, d in zip(tasks, data, strict=True)},
            "train_episodes": {t: tr for t, (tr, _) in zip(tasks, splits, strict=True)},
            "heldout_episodes": {t: va for t, (_, va) in zip(tasks, splits, strict=True)},
        }
    summary = train(
        out,
        tcfg,
        batches,
        init=init,
        device=device,
        progress=progress,
        extra_meta={**where, "tasks": tasks, **seeds},
        init_overrides={"scale_cap": scale_cap} if scale_cap else None,
        lpips_weights=lpips_weights,
    )
    typer.echo(json.dumps(summary, indent=2))


@app.command("slim")
def slim(
    init: Path = typer.Option(..., "--init", help="trained reconstructor checkpoint (the teacher)"),
    data: Path = typer.Option(
        ..., "--data", help="episode store whose training episodes drive the distillation"
    ),
    out: Path = typer.Option(Path("runs/recon/slim"), "--out", help="run directory (resumes if present)"),
    preset: Preset = "cpu",
    head_channels: int = typer.Option(None, "--head-channels", help="the slim heads' width (teacher's: 32)"),
    steps: int = typer.Option(None, "--steps"),
    batch_size: int = typer.Option(None, "--batch-size"),
    lr: float = typer.Option(None, "--lr"),
    ckpt_every: int = typer.Option(None, "--ckpt-every"),
    device: Device = "auto",
    seed: Seed = 0,
    threads: Threads = None,
    progress: Progress = True,
) -> None:
    """Distil the heads into narrower ones (faster GauDP inference); finetune the result after."""
    from gaudp.config import from_dict
    from gaudp.config import preset as get_preset
    from gaudp.data.sampler import split_episodes
    from gaudp.data.store import EpisodeStore
    from gaudp.recon.checkpoint import read_meta
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.data import EpisodeBatches
    from gaudp.recon.heldout import run_lineage
    from gaudp.recon.slim import SlimConfig, distill_heads

    _threads(threads)
    kw = {
        "head_channels": head_channels,
        "steps": steps,
        "batch_size": batch_size,
        "lr": lr,
        "ckpt_every": ckpt_every,
        "seed": seed,
    }
    scfg = dataclasses.replace(
        get_preset(SlimConfig, preset), **{k: v for k, v in kw.items() if v is not None}
    )
    meta = read_meta(init)
    teacher_cfg = from_dict(ReconConfig, meta["model"])
    teacher_channels = teacher_cfg.head_channels
    if scfg.head_channels >= teacher_channels:  # before episodes are loaded, not after
        raise BadInputError(
            f"--head-channels {scfg.head_channels}: must be below the teacher's {teacher_channels}"
        )
    store = EpisodeStore.open(data)
    # the teacher's own training episodes when it records them, so its held-out split stays unseen
    train_eps = meta.get("train_episodes")
    if isinstance(train_eps, dict):  # a joint finetune's teacher: its episodes of this store's task
        train_eps = train_eps.get(store.spec.task)
    train_eps = train_eps or split_episodes(len(store), val_ratio=0.1, seed=0)[0]
    heldout = [e for e in range(len(store)) if e not in set(train_eps)]
    batches = EpisodeBatches(store, train_eps, teacher_cfg, progress=progress)
    seeds = run_lineage(meta, str(init), {store.spec.task: [store.episodes[e]["seed"] for e in train_eps]})
    summary = distill_heads(
        out,
        init,
        batches,
        scfg,
        device=device,
        progress=progress,
        extra_meta={"data": str(data), "train_episodes": train_eps, "heldout_episodes": heldout, **seeds},
    )
    typer.echo(json.dumps(summary, indent=2))


@app.command("curves")
def curves(
    run: Path = typer.Option(..., "--run", help="run directory (holds metrics.jsonl)"),
    out: Path = typer.Option(None, "--out", help="PNG path (default RUN/curves.png)"),
    window: int = typer.Option(25, "--window", help="moving-average window in steps"),
) -> None:
    """Plot a run's loss / held-out PSNR / depth / pose curves to a PNG."""
    from gaudp.recon.curves import plot_curves

    typer.echo(str(plot_curves(run, out or run / "curves.png", window=window)))


def _scene_cfg(preset_name: str, num_scenes: int | None):
    from gaudp.config import preset
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.scenes import SceneConfig

    cfg = preset(SceneConfig, preset_name)
    m = preset(ReconConfig, preset_name)
    cfg = dataclasses.replace(
        cfg,
        height=m.image_height,
        width=m.image_width,
        context_views=min(max(cfg.context_views, m.min_views), m.max_views),
    )
    if num_scenes is not None:
        cfg = dataclasses.replace(cfg, num_scenes=num_scenes)
    return cfg
