"""`gaudp-workbench serve` (the viser app) and `gaudp-workbench record` (.rrd files).

Glue only: resolve and check paths, build the rollout source the app is given, call the library.
Records and checkpoints load only from paths given on the command line or from the configured record
folders (--records-dir, default recordings/); the browser can only pick names from that list. Replays run only
for the evaluations found under --results (default: the repository's results/), each with the checkpoint
gaudp.evaluate.resolve finds for it; `record --compare A B` replays two checkpoint dirs on one seed.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import typer

from gaudp.errors import BadInputError
from gaudp.variants import variant_name
from workbench.options import Device, Preset, Seed, Task

DEFAULT_RECORDS_DIR = Path("recordings")


def user_file(path: Path, flag: str, suffixes: tuple[str, ...]) -> Path:
    """A file the user named on the command line: must exist and have one of the suffixes."""
    p = Path(os.path.expanduser(str(path)))
    if p.suffix not in suffixes:
        raise BadInputError(
            f"{flag}: expected a {'/'.join(s or 'directory' for s in suffixes)} path, got {str(path)!r}"
        )
    if not p.exists():
        raise BadInputError(f"{flag}: no such file {str(path)!r}")
    return p.resolve()


def resolve_in(root: Path, name: str) -> Path:
    """`name` inside the configured folder `root`; traversal (.., absolute names, symlinks out) is rejected."""
    if not name or Path(name).is_absolute() or ".." in Path(name).parts:
        raise BadInputError(f"record name {name!r}: must be a relative name inside {root}")
    root_r = root.resolve()
    p = (root_r / name).resolve()
    if not p.is_relative_to(root_r):
        raise BadInputError(f"record name {name!r}: resolves outside the records folder {root}")
    return p


def list_records(dirs: list[Path]) -> dict[str, Path]:
    """Menu of saved records (*.npz) in the configured folders, keyed by a display name."""
    out: dict[str, Path] = {}
    for d in dirs:
        if not d.is_dir():
            continue
        for f in sorted(d.rglob("*.npz")):
            rel = str(f.relative_to(d))
            try:
                out[f"{d.name}/{rel}"] = resolve_in(d, rel)
            except BadInputError:
                continue  # a symlink pointing out of the folder is not offered
    return out


def _base_poses(task: str) -> np.ndarray | None:
    """Arm bases from the task spec (the store does not hold them); None for a task the sim does not know."""
    try:
        from gaudp.sim import TASKS
    except ImportError:
        return None
    spec = TASKS.get(task)
    if spec is None:
        return None
    from gaudp.evaluate.rollout import base_pose

    return np.stack([base_pose(a.p, a.yaw_deg) for a in spec.arms])


def _agent_cameras(cams, num_arms: int) -> list[str]:
    return [f"head_camera_agent{i}" for i in range(num_arms) if f"head_camera_agent{i}" in cams] or list(
        cams
    )[:num_arms]


def expert_rollout_fn(task: str, profile: str = "fast", gaussians_every: int = 4):
    """seed -> EpisodeRecord of the task's expert (gaudp.experts), rendered, with depth Gaussians."""
    from gaudp.experts.collect import run_expert
    from gaudp.sim import check_task, make_env
    from workbench.app.replay import episode_to_record

    check_task(task)
    env_box: dict = {}

    def rollout(seed: int):
        if "env" not in env_box:
            env_box["env"] = make_env(task, profile=profile)
        run = run_expert(env_box["env"], int(seed), save_states=False, render=True)
        from gaudp.experts.collect import to_episode

        ep = to_episode(run, run.frames, {"reason": run.reason})
        names = _agent_cameras(ep.rgb, ep.qpos.shape[1])
        rec = episode_to_record(
            ep, task=task, agent_cameras=names, base_poses=_base_poses(task), gaussians_every=gaussians_every
        )
        rec.source = "expert"
        if not run.success and run.reason:
            rec.steps[-1].info["failure"] = run.reason
        return rec

    return rollout


def policy_rollout_fn(ckpt: Path, task: str, device: str, browse=None):
    """seed -> EpisodeRecord of the checkpoint's policy, through the evaluation's own source and closed loop.

    Where an evaluated cell under `browse` ran this checkpoint (ResultsSource.table_cell_of), rollouts run
    under that cell's protocol (its denoising steps, step limit, profile, device), so seed s is the table's
    episode s, and they are cached as its replays are; elsewhere, at the policy's own denoising steps and
    the task's step limit on `device`. The cell is looked up at the first rollout (reading the results
    imports the simulator's task table, which the first frame does not wait for), and the console says which."""
    found: list = []  # [cell or None], once looked up

    def cell():
        if not found:
            found.append(browse.table_cell_of(ckpt, task) if browse is not None else None)
            if found[0] is not None:
                from gaudp.evaluate.replay import Protocol

                typer.echo(
                    f"workbench: rollouts under the protocol of {found[0].name} "
                    f"({Protocol.of_result(found[0].result).describe()}): its seeds replay the table's episodes"
                )
            else:
                typer.echo(
                    "workbench: no evaluated cell ran this checkpoint; rollouts at the policy's own denoising "
                    "steps and the task's step limit"
                )
        return found[0]

    def rollout(seed: int):
        if (c := cell()) is not None:
            return browse.rollout(ckpt, int(seed), c)
        from gaudp.evaluate.episode import rollout_record

        record = rollout_record(ckpt=str(ckpt), task=task, seed=int(seed), device=device)
        record.meta["rollout_note"] = (
            "At the policy's own denoising steps and the task's step limit (no evaluated cell ran it)."
        )
        return record

    return rollout


def bundled_default() -> tuple[Path | None, Path | None, str | None]:
    """(record, ckpt, task) of `make demo`: the newest bundled sample record and the first shipped policy."""
    from workbench.demo import default_args

    args = default_args()
    opts = dict(zip(args[::2], args[1::2], strict=True))
    record, ckpt = opts.get("--record"), opts.get("--ckpt")
    return (Path(record) if record else None, Path(ckpt) if ckpt else None, opts.get("--task"))


def shipped_policy(task: str) -> Path | None:
    """The shipped GauDP for `task` (checkpoints/gaudp_<task>_cpu), if there is one."""
    from workbench.demo import ROOT

    p = ROOT / "checkpoints" / f"gaudp_{task}_cpu"
    return p if (p / "meta.json").is_file() else None


def default_results() -> Path | None:
    """The repository's results/ folder (every committed plan), what the Results tab opens without --results."""
    from workbench.demo import ROOT

    p = ROOT / "results"
    return p if p.is_dir() else None


def results_source(results: Path | None, cache_dir: Path | None):
    """What the Results and Compare tabs browse: `results` (default: default_results()), replays cached in
    `cache_dir` (default: gaudp.evaluate.replay.default_cache_dir()); None without a results folder (an
    install with no results/), which the tabs say."""
    from workbench.app.replays import ResultsSource

    if results is not None and not Path(os.path.expanduser(str(results))).is_dir():
        raise BadInputError(
            f"expected a folder of evaluations (results/<plan>), got {str(results)!r}", field="results"
        )
    if cache_dir is not None and Path(cache_dir).exists() and not Path(cache_dir).is_dir():
        raise BadInputError(f"expected a folder, got the file {str(cache_dir)!r}", field="cache_dir")
    folder = Path(os.path.expanduser(str(results))) if results is not None else default_results()
    return None if folder is None else ResultsSource(folder, cache_dir)  # None: the tab says there is none


def serve_cmd(
    record: Path = typer.Option(None, "--record", help="A saved episode record (.npz) to show."),
    ckpt: Path = typer.Option(None, "--ckpt", help="Policy checkpoint: the page's button runs its rollouts."),
    task: Task = None,
    host: str = typer.Option(
        "127.0.0.1", "--host", help="Interface to bind; loopback unless you say otherwise."
    ),
    port: int = typer.Option(8080, "--port", help="Port (viser moves to the next free one if busy)."),
    records_dir: list[Path] = typer.Option(
        None, "--records-dir", help="Folders whose records the page may offer."
    ),
    seed: Seed = 1000,
    preset: Preset = "cpu",
    profile: str = typer.Option("fast", "--profile", help="Render profile for expert rollouts."),
    device: Device = "auto",
    max_seconds: float = typer.Option(
        0.0, "--max-seconds", help="Stop after this long (0 = run until Ctrl-C)."
    ),
    results: Path = typer.Option(
        None,
        "--results",
        help="Evaluations the Results tab lists and replays "
        "(e.g. results/cpu-main; default: the repository's results/, every plan).",
    ),
    cache_dir: Path = typer.Option(
        None,
        "--cache-dir",
        help="Where replays are cached (default: $GAUDP_CACHE/replays, i.e. ~/.cache/gaudp/replays).",
    ),
) -> None:
    """Serve the workbench: Gaussians, cameras, dispatched grids, action chunks and recon metrics on one timeline."""
    t_start = time.monotonic()
    browse = results_source(results, cache_dir)
    if record is None and task is None and ckpt is None:  # a bare `serve` opens what `make demo` opens
        record, ckpt, task = bundled_default()
        if record is None and task is None:
            raise BadInputError(
                "serve: nothing bundled to show; pass --record PATH, or --task TASK (with --ckpt CKPT)"
            )
        typer.echo(
            f"workbench: the bundled default: --record {record}"
            + (f" --ckpt {ckpt} --task {task}" if ckpt else "")
        )
    elif (
        task is not None and ckpt is None and record is None and (shipped := shipped_policy(task)) is not None
    ):
        ckpt = shipped
        typer.echo(f"workbench: rollouts of the shipped policy {shipped}")
    elif task is not None and ckpt is None and record is None:
        typer.echo(
            f"workbench: no policy is shipped for {task}; rollouts run the task's expert (pass --ckpt, or "
            f"train one: gaudp-workbench reproduce plans/cpu-main.toml --only 'eval/{task}/gaudp')"
        )
    if ckpt is not None and task is None:
        raise BadInputError("--ckpt: also pass --task TASK")
    if device not in ("auto", "cpu", "cuda"):
        raise BadInputError(f"--device: expected auto, cpu or cuda, got {device!r}")
    if not 0 <= port <= 65535:
        raise BadInputError(f"--port: expected 0..65535, got {port}")
    record_path = user_file(record, "--record", (".npz",)) if record is not None else None
    ckpt_path = user_file(ckpt, "--ckpt", (".safetensors", ".pt", "")) if ckpt is not None else None
    from workbench.app.boot import make_server  # light: viser only; the page loads while we read

    server = make_server(host, port)
    typer.echo(f"workbench: http://{host}:{server.get_port()}")
    try:
        from gaudp.config import preset as get_preset
        from workbench.app.record_io import load_record
        from workbench.app.server import AppConfig, attach

        cfg = get_preset(AppConfig, preset)
        rec = load_record(record_path) if record_path is not None else None
        menu = list_records(list(records_dir) if records_dir else [DEFAULT_RECORDS_DIR])

        def make_rollout_fn():
            if ckpt_path is not None:
                return policy_rollout_fn(ckpt_path, task, device, browse)
            return expert_rollout_fn(task, profile=profile) if task is not None else None

        # with a record to show, the page gets it first and the policy (torch, the simulator) loads after
        rollout_fn = make_rollout_fn() if rec is None else None
        app = attach(server, rec, rollout_fn=rollout_fn, config=cfg, records=menu, results=browse)
        app.wait_idle(120, overlays=False)
        typer.echo(f"workbench: first frame ready {time.monotonic() - t_start:.2f} s after start")
        if browse is not None:
            typer.echo(f"workbench: results from {browse.results_dir}, replays cached in {browse.cache_dir}")
        if rec is not None and (later := make_rollout_fn()) is not None:
            app.set_rollout_fn(later)
            typer.echo("workbench: rollouts ready")
    except BaseException:
        server.stop()
        raise
    if rec is None and rollout_fn is not None:
        app.seed_number.value = seed
        app.start_rollout(seed)
    t0 = time.monotonic()
    try:
        while not max_seconds or time.monotonic() - t0 < max_seconds:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        app.close()
        server.stop()


def record_cmd(
    out: Path = typer.Option(
        None, "--out", help="Where the .rrd goes (default recordings/<task>_seed<S>_<src>.rrd)."
    ),
    store: Path = typer.Option(None, "--store", help="An episode store (zarr) to replay from."),
    episode: int = typer.Option(0, "--episode", help="Episode index in the store."),
    record: Path = typer.Option(None, "--record", help="A saved episode record (.npz) instead of a store."),
    rollout: bool = typer.Option(
        False, "--rollout", help="Run a new episode (--task, --seed; --ckpt or the expert)."
    ),
    task: Task = None,
    seed: Seed = 1000,
    ckpt: Path = typer.Option(
        None, "--ckpt", help="--rollout: policy run or checkpoint dir (default: the expert)."
    ),
    max_steps: int = typer.Option(None, "--max-steps", help="--rollout: step limit (default: the task's)."),
    recon_a: Path = typer.Option(None, "--recon-a", help="Reconstructor checkpoint shown as `pretrained`."),
    recon_b: Path = typer.Option(
        None, "--recon-b", help="Reconstructor checkpoint shown as `finetuned` (grids)."
    ),
    every: int = typer.Option(4, "--every", help="With --recon-a/-b: reconstruct every k-th step."),
    reference_step: int = typer.Option(
        None, "--reference-step", help="Recon panel step (default: the middle)."
    ),
    device: Device = "auto",
    npz: Path = typer.Option(None, "--npz", help="Also save the episode as a record (.npz) for `serve`."),
    gaussians_every: int = typer.Option(
        4, "--gaussians-every", help="Store replay: depth Gaussians every k steps (0 = none)."
    ),
    rrd_gaussians_every: int = typer.Option(
        1, "--rrd-gaussians-every", help="Log every k-th Gaussian field in the .rrd."
    ),
    max_gaussians: int = typer.Option(200_000, "--max-gaussians", help="Cap per logged Gaussian field."),
    compare: tuple[Path, Path] | None = typer.Option(
        None,
        "--compare",
        metavar="A B",
        help="Two policy checkpoint dirs of --task, replayed on --seed and written as one A/B .rrd.",
    ),
    inference_steps: int = typer.Option(
        None, "--inference-steps", min=1, help="--compare: denoising steps (default: each policy's own)."
    ),
    cache_dir: Path = typer.Option(None, "--cache-dir", help="--compare: replay cache (default: serve's)."),
) -> None:
    """Write an .rrd (rerun) of an expert episode from a store, a saved record, or a new rollout.

    With --recon-a/--recon-b the reconstructors' own Gaussians (pretrained / finetuned), the dispatched grids
    and a recon panel (renders, PSNR / SSIM / LPIPS) replace whatever fields the episode had. With
    --compare A B, two policies on one seed as one A/B recording whose blueprint opens on the comparison.
    """
    from workbench.app.record_io import load_record, save_record
    from workbench.rerun_log import write_rrd

    pair = [p for p in (compare or ()) if p is not None]
    if pair:
        if sum([store is not None, record is not None, rollout]) or len(pair) != 2:
            raise BadInputError(
                "record: --compare A B takes two checkpoint dirs, without --store, --record or --rollout"
            )
        return compare_rrd(
            pair,
            task,
            seed,
            out,
            inference_steps=inference_steps,
            max_steps=max_steps,
            device=device,
            cache_dir=cache_dir,
            max_gaussians=max_gaussians,
        )
    if sum([store is not None, record is not None, rollout]) != 1:
        raise BadInputError(
            "record: pass exactly one of --store STORE (with --episode I), --record PATH, --rollout "
            "or --compare A B"
        )
    if rollout and task is None:
        raise BadInputError("--rollout: also pass --task TASK")
    if not rollout and ckpt is not None:
        raise BadInputError("--ckpt: only with --rollout")
    if out is not None and out.suffix != ".rrd":
        raise BadInputError(f"--out: expected a .rrd file name, got {str(out)!r}")
    if npz is not None and npz.suffix != ".npz":
        raise BadInputError(f"--npz: expected a .npz file name, got {str(npz)!r}")
    if device not in ("auto", "cpu", "cuda"):
        raise BadInputError(f"--device: expected auto, cpu or cuda, got {device!r}")
    recon_paths = {
        name: user_file(p, flag, (".ckpt", ""))
        for name, p, flag in (("pretrained", recon_a, "--recon-a"), ("finetuned", recon_b, "--recon-b"))
        if p is not None
    }
    models = None
    if recon_paths:  # load before a long rollout so a bad path fails at once
        from gaudp.evaluate.recon_fields import load_models

        models = load_models(recon_paths, device=device)
    if rollout:
        from gaudp.evaluate.episode import record_episode

        rec = record_episode(
            task,
            seed,
            ckpt=user_file(ckpt, "--ckpt", ("",)) if ckpt is not None else None,
            device=device,
            max_steps=max_steps,
        )
    elif record is not None:
        rec = load_record(user_file(record, "--record", (".npz",)))
    else:
        from gaudp.data import EpisodeStore
        from workbench.app.replay import episode_to_record

        if not Path(store).is_dir():
            raise BadInputError(f"--store: expected an episode store directory, got {str(store)!r}")
        st = EpisodeStore.open(Path(store).resolve())
        if not 0 <= episode < len(st):
            raise BadInputError(f"--episode: expected 0..{len(st) - 1}, got {episode}")
        ep = st.read_episode(episode)
        task = st.spec.task
        rec = episode_to_record(
            ep,
            task=task,
            agent_cameras=list(st.spec.agent_cameras),
            base_poses=_base_poses(task),
            gaussians_every=0 if models else gaussians_every,
        )
    if models:
        from gaudp.evaluate.recon_fields import add_reconstructions

        add_reconstructions(rec, models, every=every, reference_step=reference_step)
        rec.meta["recon"]["checkpoints"] = {k: str(v) for k, v in recon_paths.items()}
        m = rec.meta["recon"]["metrics"]
        typer.echo(
            "recon: " + ", ".join(f"{k} PSNR {v['psnr']:.2f} SSIM {v['ssim']:.3f}" for k, v in m.items())
        )
    if npz is not None:
        typer.echo(f"record: {save_record(rec, npz, compress=True)}")
    path = write_rrd(rec, out, gaussians_every=rrd_gaussians_every, max_gaussians=max_gaussians)
    typer.echo(
        f"rrd: {path} ({path.stat().st_size / 1e6:.1f} MB, {rec.num_steps} steps, "
        f"{'success' if rec.success else 'failure'})"
    )


def _compare_choice(path: Path, who: str, task: str, protocol):
    """A --compare checkpoint as a PolicyChoice; a missing dir or another task's policy is a one-line error."""
    import json

    from workbench.app.replays import PolicyChoice

    p = Path(os.path.expanduser(str(path)))
    try:
        meta = json.loads((p / "meta.json").read_text())
    except (OSError, ValueError):
        raise BadInputError(
            f"{who} {str(path)!r} is not a policy checkpoint dir (no readable meta.json)", field="compare"
        ) from None
    if meta.get("task") != task:
        raise BadInputError(
            f"{who} {str(path)!r} is a policy of {meta.get('task')}, not of --task {task}", field="compare"
        )
    ablation = meta.get("ablation", "none")
    kind = variant_name(str(meta.get("policy_kind")), ablation)
    return PolicyChoice(f"{kind} · {p.name}", task, p.resolve(), protocol, f"`{p}`")


def compare_rrd(
    pair: list[Path],
    task: str | None,
    seed: int,
    out: Path | None,
    *,
    inference_steps: int | None,
    max_steps: int | None,
    device: str,
    cache_dir: Path | None,
    max_gaussians: int,
) -> None:
    """`record --compare A B`: both policies replayed on `seed` (through the replay cache), one A/B .rrd."""
    from gaudp.evaluate.replay import Protocol
    from gaudp.sim import check_task
    from workbench.app.replays import ResultsSource
    from workbench.rerun_compare import write_compare_rrd

    if task is None:
        raise BadInputError("--compare: also pass --task TASK")
    check_task(task)
    if out is not None and out.suffix != ".rrd":
        raise BadInputError(f"--out: expected a .rrd file name, got {str(out)!r}")
    if device == "auto":
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
    proto = Protocol(task, inference_steps=inference_steps, max_steps=max_steps, device=device.split(":")[0])
    a, b = (_compare_choice(p, who, task, proto) for p, who in zip(pair, ("A", "B"), strict=True))
    ra, rb = ResultsSource(None, cache_dir).compare(a, b, seed)
    for who, rep in (("A", ra), ("B", rb)):
        rec = rep.record
        typer.echo(
            f"{who}: {rec.source}, {'success' if rec.success else 'failure'} in {rec.meta.get('steps')} steps "
            f"({'from the cache' if rep.cached else f'replayed in {rep.seconds:.0f} s'}: {rep.path})"
        )
    path = write_compare_rrd(
        ra.record, rb.record, out, labels=(a.label, b.label), max_gaussians=max_gaussians
    )
    typer.echo(f"rrd: {path} ({path.stat().st_size / 1e6:.1f} MB)")
