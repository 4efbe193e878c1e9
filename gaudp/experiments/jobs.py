"""A plan -> a graph of jobs. Each job is one `gaudp-workbench` command that resumes by itself when rerun
(collect, train-recon, train, eval and export all do), plus the jobs it waits for.

Layout under the work directory W (large, never committed):
  W/data/<task>             expert store             collect/<task>
  W/recon/<task>            reconstructor finetune   recon/<task>        (GauDP variants only)
  W/train/<task>/<method>   policy run               train/<task>/<method>
  W/eval/<task>/<method>    closed-loop eval         eval/<task>/<method>
  W/heldout/<task>          held-out expert store    collect-heldout/<task>  (recon comparison, reliance)
  W/reliance/<task>/<method> input reliance          reliance/<task>/<method>
and the exports go to the plan's export.out (checkpoints/): export-recon/<task>, export/<task>/<method>.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

from gaudp.experiments.plan import Plan
from gaudp.variants import path_component, variant_named


@dataclass(frozen=True)
class Stage:
    """What the runner knows of a kind of job before it has measured one. estimate_s: rough seconds of one
    core, for the ETA where no ledger has a line alike; finishes_cell: it turns finished work into a cell's
    committed files, so when it is ready it runs before the jobs that start new work."""

    name: str
    estimate_s: float
    finishes_cell: bool = False


STAGES: dict[str, Stage] = {
    s.name: s
    for s in (
        Stage("collect", 900.0),  # an expert store, or a held-out one (job id collect-heldout/<task>)
        Stage("recon", 600.0),
        Stage("train", 3600.0),
        Stage("eval", 1800.0, finishes_cell=True),
        Stage("recon-compare", 300.0, finishes_cell=True),
        Stage("reliance", 120.0, finishes_cell=True),
        Stage("export-recon", 10.0, finishes_cell=True),
        Stage("export", 10.0, finishes_cell=True),
    )
}


@dataclass
class Job:
    """id: stage/task[/method]; argv: the gaudp-workbench arguments; deps: job ids that must finish first;
    out: the directory the command writes; protocol: for an eval, the fields its results.json must carry
    for a committed result to stand for it (episodes, seeds, denoising steps, step cap, and for a trained
    cell the policy's parameter count); for a training, the parameter count its run must have. steps: the
    optimisation steps a training runs to, and an evaluation's trained policy was trained for (0: a fixed
    checkpoint, or another stage). threads: the torch threads its process runs (see spread_over_cores)."""

    id: str
    stage: str
    task: str
    method: str | None
    argv: list[str]
    deps: list[str] = field(default_factory=list)
    out: str = ""
    protocol: dict = field(default_factory=dict)
    steps: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise ValueError(f"job {self.id}: stage {self.stage!r} is not one of {', '.join(STAGES)}")

    @property
    def workers(self) -> int:
        """The worker processes its command starts (--workers; 1 without)."""
        return int(self.argv[self.argv.index("--workers") + 1]) if "--workers" in self.argv else 1

    @property
    def cores(self) -> int:
        """The cores it holds: an evaluation's worker processes share its episodes, a training's threads its
        steps."""
        return max(self.threads, self.workers)


def spread_over_cores(job: Job, cores: int) -> Job:
    """The job with `cores` cores to use: torch threads for a training or a reconstructor finetune, worker
    processes (one thread each, disjoint seeds) for an evaluation. A collection keeps the plan's workers: its
    workers shard the seeds, so their count is part of which demos the store holds. Threads and eval workers
    change no result a cell reports, only how soon it is there: a job longer than the time a machine is held
    can finish on two cores where it cannot on one."""
    if cores < 1:
        raise ValueError(f"cores must be >= 1, got {cores}")
    argv = list(job.argv)
    threads = job.threads
    if job.stage in ("train", "recon"):
        threads = cores
        if "--threads" in argv:
            argv[argv.index("--threads") + 1] = str(cores)
    elif job.stage == "eval" and "--workers" in argv:
        i = argv.index("--workers") + 1
        argv[i] = str(max(int(argv[i]), cores))
    return replace(job, argv=argv, threads=threads)


def _parameters(method: str, preset: str, task: str, overrides: dict | None = None, where: str = "") -> int:
    """The policy's parameter count under this plan's recipe (with its [train] set overrides): a trained
    run or a result of another architecture (another preset's widths, a recipe changed since) is not this
    cell's. An override the policy config refuses is a one-line error naming the plan's field."""
    from gaudp.policy.params import policy_parameters
    from gaudp.sim import TASKS

    v = variant_named(method)
    arms = TASKS[task].num_arms
    if not overrides:
        return policy_parameters(v.kind, preset, arms, v.ablation)
    from gaudp.errors import BadInputError
    from gaudp.policy.params import config_parameters
    from gaudp.policy.run import overridden_policy_config

    try:
        cfg = overridden_policy_config(v.kind, preset, arms, v.ablation, overrides)
    except BadInputError as e:
        raise BadInputError(f"{where} [train] set, for {method}: {e.detail}".strip()) from None
    return config_parameters(cfg)


def train_steps(plan: Plan) -> int:
    """The optimisation steps the plan's trainings run to: its [train] set `train.steps`, else its steps, else
    the preset's (what `train` resolves from the same arguments)."""
    given = plan.train.overrides.get("train.steps") or plan.train.steps
    if given:
        return int(given)
    from gaudp.config import preset
    from gaudp.policy.trainer import TrainConfig

    return int(preset(TrainConfig, plan.preset).steps)


def reliance_file(results: Path, task: str, method: str) -> Path:
    """Where a cell's input reliance is published: beside its main protocol's result."""
    return results / task / path_component(method) / "reliance.json"


def cell_dirname(method: str, protocol: str = "") -> str:
    """The results / eval folder of one cell under one eval protocol: 'gaudp-unify_coords@ddpm100'."""
    return path_component(method) + (f"@{protocol}" if protocol else "")


def export_name(method: str, task: str, preset: str) -> str:
    return f"{path_component(method)}_{task}_{preset}"


def _collect_argv(
    task: str, episodes: int, out: Path, profile: str, seed_start: int, workers: int = 0
) -> list[str]:
    """A `collect` command: `episodes` successful expert episodes of `task` from seed `seed_start` into `out`."""
    argv = ["collect", "--task", task, "--episodes", str(episodes), "--out", str(out), "--profile", profile]
    argv += ["--seed-start", str(seed_start)] + (["--workers", str(workers)] if workers else [])
    return argv + ["--quiet"]


def _reliance_job(
    plan: Plan,
    task: str,
    method: str,
    tdir: Path,
    heldout: Path,
    w: Path,
    train_deps: list[str],
    recipe: dict,
) -> Job:
    """`reliance` on the cell's policy over the held-out store, with the denoising steps of the plan's main
    protocol for this method (else of the first protocol that evaluates it). `recipe`: the trained cell's
    parameter count, so a cell trained again under a changed recipe is measured again."""
    out = w / "reliance" / task / path_component(method)
    argv = ["reliance", "--ckpt", str(tdir), "--data", str(heldout), "--windows", str(plan.reliance.windows)]
    evaluating = [e for e in plan.eval if not e.methods or method in e.methods] or plan.eval
    main = next((e for e in evaluating if not e.name), evaluating[0])
    steps = main.inference_steps.get(variant_named(method).kind)
    argv += ["--inference-steps", str(steps)] if steps else []
    argv += ["--out", str(out / "reliance.json")]
    protocol = {"windows": plan.reliance.windows} | ({"inference_steps": steps} if steps else {}) | recipe
    return Job(
        f"reliance/{task}/{method}",
        "reliance",
        task,
        method,
        argv,
        [*train_deps, f"collect-heldout/{task}"],
        out=str(out),
        protocol=protocol,
    )


def build_jobs(plan: Plan, workdir: str | Path) -> dict[str, Job]:
    """Every job of the plan, in an order that respects the dependencies."""
    w = Path(workdir)
    jobs: dict[str, Job] = {}

    def add(job: Job) -> None:
        jobs[job.id] = job

    c, r, t, x = plan.collect, plan.recon, plan.train, plan.export
    steps_trained = train_steps(plan) if plan.methods else 0
    needs_recon = any(variant_named(m).uses_gaussians for m in plan.methods)
    for task in plan.tasks:
        store = w / "data" / task
        add(
            Job(
                f"collect/{task}",
                "collect",
                task,
                None,
                _collect_argv(task, c.episodes, store, c.profile, c.seed_start, c.workers),
                out=str(store),
            )
        )
        recon_ckpt, recon_deps = r.checkpoints.get(task, r.init), []
        if needs_recon and r.steps > 0 and task not in r.checkpoints:
            rdir = w / "recon" / task
            add(
                Job(
                    f"recon/{task}",
                    "recon",
                    task,
                    None,
                    [
                        "train-recon",
                        "finetune",
                        "--init",
                        r.init,
                        "--data",
                        str(store),
                        "--out",
                        str(rdir),
                        "--preset",
                        r.preset or plan.preset,
                        "--steps",
                        str(r.steps),
                        "--alpha-depth",
                        str(r.alpha_depth),
                        "--ssim-weight",
                        str(r.ssim_weight),
                        "--aniso-weight",
                        str(r.aniso_weight),
                        "--recipe",
                        r.recipe,
                        "--threads",
                        "1",
                        "--no-progress",
                    ],
                    deps=[f"collect/{task}"],
                    out=str(rdir),
                )
            )
            recon_ckpt, recon_deps = str(rdir / "final.ckpt"), [f"recon/{task}"]
        heldout = w / "heldout" / task
        if plan.uses_heldout:
            add(
                Job(
                    f"collect-heldout/{task}",
                    "collect",
                    task,
                    None,
                    _collect_argv(task, r.heldout_episodes, heldout, c.profile, r.heldout_seed_start),
                    out=str(heldout),
                )
            )
        if needs_recon and r.compare_to:
            cdir = w / "recon-compare" / task
            add(
                Job(
                    f"recon-compare/{task}",
                    "recon-compare",
                    task,
                    None,
                    [
                        "compare",
                        "--a",
                        r.compare_to,
                        "--b",
                        recon_ckpt,
                        "--data",
                        str(heldout),
                        "--out",
                        str(cdir),
                    ]
                    + ["--images", "2", "--seed", "0"],
                    deps=[f"collect-heldout/{task}", *recon_deps],
                    out=str(cdir),
                )
            )
        for method in plan.methods:
            v = variant_named(method)
            fixed = plan.checkpoints.get(f"{task}/{method}")
            tdir = Path(fixed) if fixed else w / "train" / task / path_component(method)
            recipe = (
                {}
                if fixed
                else {"parameters": _parameters(method, plan.preset, task, t.overrides, plan.path)}
            )
            train_deps = []
            if not fixed:
                argv = [
                    "train",
                    "--policy",
                    v.kind,
                    "--ablation",
                    v.ablation,
                    "--task",
                    task,
                    "--data",
                    str(store),
                    "--preset",
                    plan.preset,
                    "--out",
                    str(tdir),
                    "--seed",
                    str(t.seed),
                    "--no-progress",
                ]
                argv += ["--steps", str(t.steps)] if t.steps else []
                argv += ["--batch-size", str(t.batch_size)] if t.batch_size else []
                argv += [a for k, val in t.overrides.items() for a in ("--set", f"{k}={json.dumps(val)}")]
                deps = [f"collect/{task}"]
                if v.uses_gaussians:
                    argv += ["--recon", recon_ckpt]
                    deps += recon_deps
                add(
                    Job(
                        f"train/{task}/{method}",
                        "train",
                        task,
                        method,
                        argv,
                        deps,
                        str(tdir),
                        recipe,
                        steps_trained,
                    )
                )
                train_deps = [f"train/{task}/{method}"]
            if method in plan.reliance.methods:
                add(_reliance_job(plan, task, method, tdir, heldout, w, train_deps, recipe))
            for e in (e for e in plan.eval if not e.methods or method in e.methods):
                cell = cell_dirname(method, e.name)
                edir = w / "eval" / task / cell
                argv = [
                    "eval",
                    "--ckpt",
                    str(tdir),
                    "--task",
                    task,
                    "--episodes",
                    str(e.episodes),
                    "--seed-start",
                    str(e.seed_start),
                    "--out",
                    str(edir),
                    "--workers",
                    str(e.workers),
                    "--record",
                    "none",
                ]
                # the plan's store: the seed-overlap check, and what a step cap is a multiple of (fixed
                # checkpoints were trained on the same recipe's store)
                argv += ["--train-data", str(store)] if not fixed or e.step_cap else []
                steps = e.inference_steps.get(v.kind)
                argv += ["--inference-steps", str(steps)] if steps else []
                argv += ["--max-steps", str(e.max_steps)] if e.max_steps else []
                argv += ["--step-cap", repr(float(e.step_cap))] if e.step_cap else []  # exact
                deps = list(train_deps) or ([f"collect/{task}"] if e.step_cap else [])
                argv += [a for p in e.robustness for a in ("--robustness", p)]
                jid = f"eval/{task}/{method}" + (f"@{e.name}" if e.name else "")
                protocol = {"episodes": e.episodes, "seed_start": e.seed_start}
                protocol |= (
                    {"step_cap": float(e.step_cap)} if e.step_cap else {"max_steps": e.max_steps or None}
                )
                protocol |= {"inference_steps": steps} if steps else {}
                protocol |= {"robustness": list(e.robustness)} if e.robustness else {}
                protocol |= recipe
                add(
                    Job(
                        jid,
                        "eval",
                        task,
                        method,
                        argv,
                        deps,
                        out=str(edir),
                        protocol=protocol,
                        steps=0 if fixed else steps_trained,
                    )
                )
        exported = [m for m in x.methods if f"{task}/{m}" not in plan.checkpoints]
        recon_export = Path(r.checkpoints.get(task) or Path(x.out) / f"recon_{task}_{plan.preset}")
        if task not in r.checkpoints and any(variant_named(m).uses_gaussians for m in exported):
            add(
                Job(
                    f"export-recon/{task}",
                    "export-recon",
                    task,
                    None,
                    ["export", recon_ckpt, "--out", str(recon_export), "--dtype", x.recon_storage],
                    list(recon_deps),
                    out=str(recon_export),
                )
            )
        for method in exported:
            v = variant_named(method)
            out = Path(x.out) / export_name(method, task, plan.preset)
            argv = ["export", str(w / "train" / task / path_component(method)), "--out", str(out)]
            argv += ["--dtype", x.policy_storage]
            deps = [f"train/{task}/{method}"]
            if v.uses_gaussians:
                argv += ["--recon", str(recon_export)]
                deps += [] if task in r.checkpoints else [f"export-recon/{task}"]
            add(Job(f"export/{task}/{method}", "export", task, method, argv, deps, out=str(out)))
    return jobs
