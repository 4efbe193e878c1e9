"""Closed-loop evaluation over a seed range: RoboFactory's protocol (100 episodes, seeds 1000-1099).

Output directory::

    OUT/eval.json        what is being evaluated (checked on resume: another source/task is refused)
    OUT/episodes.jsonl   one line per finished episode, appended under a file lock (the resume truth;
                         gaudp.evaluate.episode_log)
    OUT/results.json     summary: success rate, Wilson 95 %, mean steps to success, policy calls/s, params
    OUT/results.md       the same as a markdown table
    OUT/records/         EpisodeRecords of failures (or all), written by the caller's `record_writer`

Resumable: a killed run leaves finished episodes in the JSONL (a torn last line is dropped); a restart
evaluates only the seeds not yet there, so the final count is exactly N with no duplicates. Workers are
separate processes over disjoint seed subsets, each with its own env and policy.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from gaudp.choices import EVAL_SOURCES, RECORD_MODES, TRUNK_DTYPE_CHOICES
from gaudp.config import register_presets, to_dict
from gaudp.errors import BadInputError, GaudpError, MismatchError
from gaudp.evaluate.episode_log import EPISODES_FILE, append_episode, episode_row, read_episodes
from gaudp.evaluate.robustness import check_perturbations, make_perturbation
from gaudp.evaluate.rollout import SUCCESS_CHECKS, RolloutConfig, rollout
from gaudp.evaluate.stats import summarize_episodes
from gaudp.evaluate.step_cap import cap_for_store, check_step_cap
from gaudp.io import (
    atomic_write_json,
    atomic_write_text,
    checkout_relative,
    die_with_parent,
    package_versions,
)
from gaudp.types import EpisodeRecord

SOURCES = tuple(EVAL_SOURCES)
DEVICES = ("auto", "cpu", "cuda")
EVAL_FILE, RESULTS_FILE, RESULTS_MD = "eval.json", "results.json", "results.md"
RESUME_KEYS = (
    "task",
    "source",
    "ckpt",
    "robustness",
    "max_steps",
    "step_cap",
    "success_check",
    "profile",
    "inference_steps",
    "recon_dtype",
    "parameters",
)

RecordWriter = Callable[[EpisodeRecord, Path], list[str]]


@dataclass
class EvalConfig:
    """One evaluation. profile None = the checkpoint's recorded render profile, else "fast"."""

    task: str = "LiftBarrier-rf"
    episodes: int = 100
    seed_start: int = 1000
    workers: int = 1
    record: str = "failures"
    robustness: tuple[str, ...] = ()
    device: str = "auto"
    max_steps: int | None = None
    step_cap: float | None = (
        None  # stop at ceil(step_cap x the longest training demo) (gaudp.evaluate.step_cap)
    )
    profile: str | None = None
    success_check: str = "step"
    inference_steps: int | None = None
    threads: int = 1  # torch threads per worker: 1 s vs 4.5 s per cpu-preset DP call on the shared 2-core box
    recon_dtype: str = "auto"  # GauDP's reconstructor blocks (gaudp.choices.TRUNK_DTYPE_CHOICES)

    def __post_init__(self) -> None:
        from gaudp.sim import check_task, get_profile

        check_task(self.task)
        if self.episodes < 1:
            raise BadInputError(
                f"expected a positive number of episodes, got {self.episodes}", field="episodes"
            )
        from gaudp.sim.spec import check_seed

        check_seed(self.seed_start, "seed_start", self.episodes)
        if self.workers < 1:
            raise BadInputError(f"expected >= 1, got {self.workers}", field="workers")
        if self.record not in RECORD_MODES:
            raise BadInputError(f"{self.record!r} is not one of {', '.join(RECORD_MODES)}", field="record")
        if self.device not in DEVICES:
            raise BadInputError(f"{self.device!r} is not one of {', '.join(DEVICES)}", field="device")
        if self.success_check not in SUCCESS_CHECKS:
            raise BadInputError(
                f"{self.success_check!r} is not one of {', '.join(SUCCESS_CHECKS)}", field="success_check"
            )
        if self.max_steps is not None and self.max_steps < 1:
            raise BadInputError(
                f"expected a positive number of steps, got {self.max_steps}", field="max_steps"
            )
        self.step_cap = check_step_cap(self.step_cap)
        if self.profile is not None:
            get_profile(self.profile)
        if self.threads < 1:
            raise BadInputError(f"expected >= 1, got {self.threads}", field="threads")
        if self.recon_dtype not in TRUNK_DTYPE_CHOICES:
            raise BadInputError(
                f"{self.recon_dtype!r} is not one of {', '.join(TRUNK_DTYPE_CHOICES)}", field="recon_dtype"
            )
        self.robustness = check_perturbations(tuple(self.robustness))

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed_start, self.seed_start + self.episodes))


register_presets(
    EvalConfig,
    {
        "tiny": EvalConfig(episodes=2, max_steps=20, record="none"),
        "cpu": EvalConfig(episodes=100),
        "paper": EvalConfig(episodes=100, profile="paper", success_check="chunk"),
    },
)


@dataclass
class EvalReport:
    out: Path
    summary: dict[str, Any]
    new_episodes: int
    warnings: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------- sources


def resolve_device(device: str):
    from gaudp.training import resolve_device as _rd

    return _rd(device)


def checked_checkpoint(ckpt: str | os.PathLike, task: str) -> tuple[Path, dict]:
    """(checkpoint dir, meta) of a policy checkpoint for `task`; no checkpoint there, or one of another task
    or arm count, is a one-line error naming the flag."""
    from gaudp.policy.checkpoint import check_meta, read_meta, resolve_checkpoint
    from gaudp.sim import check_task

    spec = check_task(task)
    ckpt_dir = resolve_checkpoint(ckpt)
    if ckpt_dir is None:
        raise BadInputError(
            f"{ckpt}: no policy checkpoint there (expected meta.json or checkpoints/latest.json)",
            field="ckpt",
        )
    meta = read_meta(ckpt_dir)
    check_meta(meta, ckpt_dir, task=task, num_arms=spec.num_arms)
    return ckpt_dir, meta


def load_eval_policy(
    ckpt: str | os.PathLike,
    task: str,
    device: str = "auto",
    recon: str | os.PathLike | None = None,
    recon_dtype: str = "auto",
):
    """(policy, meta, ckpt_dir) for `task`: a checkpoint of another task or arm count is a one-line MismatchError.

    GauDP's frozen reconstructor comes from `recon`, else from the path recorded in the checkpoint meta; its
    transformer blocks run in `recon_dtype` (gaudp.recon.model.resolve_trunk_dtype).
    """
    from gaudp.policy.checkpoint import load_policy, recorded_recon_path
    from gaudp.sim import check_task

    ckpt_dir, meta = checked_checkpoint(ckpt, task)
    spec = check_task(task)
    reconstructor = None
    if uses_reconstructor(meta):
        path = recon or recorded_recon_path(meta, ckpt_dir)
        if not path:
            raise BadInputError(
                f"{ckpt_dir} is a GauDP policy and records no reconstructor path; pass --recon", field="recon"
            )
        if not Path(path).exists():
            raise BadInputError(
                f"reconstructor checkpoint {path} (from the policy meta) does not exist", field="recon"
            )
        from gaudp.recon.checkpoint import load_checkpoint

        reconstructor = load_checkpoint(path).model
    dev = resolve_device(device)
    policy, meta = load_policy(
        ckpt_dir, reconstructor=reconstructor, device=dev, task=task, num_arms=spec.num_arms
    )
    if getattr(policy, "reconstructor", None) is not None:
        from gaudp.recon.model import resolve_trunk_dtype

        policy.reconstructor.set_trunk_dtype(resolve_trunk_dtype(recon_dtype, dev))
    return policy, meta, ckpt_dir


def build_source(spec: dict):
    """An ActionSource from a picklable description (what worker processes receive)."""
    from gaudp.evaluate.observation import agent_cameras
    from gaudp.evaluate.sources import ExpertReplaySource, HoldSource, PolicySource

    kind = spec["source"]
    if kind == "hold":
        return HoldSource()
    if kind == "expert":
        return ExpertReplaySource(spec["task"])
    policy, meta, _ = load_eval_policy(
        spec["ckpt"], spec["task"], spec["device"], spec.get("recon"), spec.get("recon_dtype", "auto")
    )
    name = f"policy:{meta.get('policy_kind')}" + (
        "" if meta.get("ablation", "none") == "none" else f"-{meta['ablation']}"
    )
    return PolicySource(
        policy,
        agent_cameras(spec["task"]),
        device=next(policy.parameters()).device,
        name=name,
        record_gaussians=spec.get("record_gaussians", False),
        num_inference_steps=spec.get("inference_steps"),
    )


def training_store(
    meta: dict, ckpt_dir: Path | None, train_data: str | os.PathLike | None = None
) -> tuple[Any, str]:
    """The policy's training store: an explicit one (which must open), else the path its checkpoint meta or
    run config.json records; (None, "") when none of those opens."""
    from gaudp.data import EpisodeStore

    if train_data:
        try:
            return EpisodeStore.open(train_data), str(train_data)
        except GaudpError as e:
            raise BadInputError(f"--train-data {train_data}: {e}", field="train_data") from None
    cands = []
    for d in (meta.get("data"), meta.get("data_path"), meta.get("store")):
        if isinstance(d, dict):
            d = d.get("path")
        if d:
            cands.append(d)
    if ckpt_dir is not None:
        for run_cfg in (ckpt_dir.parent.parent / "config.json", ckpt_dir.parent / "config.json"):
            if run_cfg.is_file():
                try:
                    rc = json.loads(run_cfg.read_text())
                except ValueError:
                    continue
                d = rc.get("data") or rc.get("data_path")
                if isinstance(d, dict):
                    d = d.get("path")
                if d:
                    cands.append(d)
    for c in cands:
        try:
            return EpisodeStore.open(c), str(c)
        except GaudpError:
            continue
    return None, ""


def training_seeds(
    meta: dict, ckpt_dir: Path | None, train_data: str | os.PathLike | None = None
) -> tuple[set[int] | None, str]:
    """Seeds the policy was trained on, from meta ("train_seeds" or a "data" store path), the run's
    config.json, or an explicit store; (None, "") when nothing records them."""
    if meta.get("train_seeds"):
        return {int(s) for s in meta["train_seeds"]}, "checkpoint meta"
    store, where = training_store(meta, ckpt_dir, train_data)
    if store is None:
        return None, ""
    return {int(e["seed"]) for e in store.episodes}, where


# ---------------------------------------------------------------------------------------------- JSONL


# ---------------------------------------------------------------------------------------------- workers


def _run_seeds(
    cfg: EvalConfig,
    out: Path,
    source_spec: dict,
    seeds: list[int],
    record_writer: RecordWriter | None,
    profile: str,
    bar=None,
) -> int:
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        return _run_seeds_inner(cfg, out, source_spec, seeds, record_writer, profile, bar)
    finally:
        torch.set_num_threads(threads)


def _run_seeds_inner(cfg, out, source_spec, seeds, record_writer, profile, bar) -> int:
    from gaudp.sim import make_env

    source = build_source(source_spec)
    record_frames = cfg.record != "none"
    visual = any(p in cfg.robustness for p in ("lighting", "camera-jitter"))  # need the render system
    render = source.needs_observation or record_frames or visual
    env = make_env(cfg.task, profile=profile, render=render)
    rcfg = RolloutConfig(
        max_steps=cfg.max_steps, record_frames=record_frames, success_check=cfg.success_check
    )
    perturb = make_perturbation(cfg.robustness)
    path = out / EPISODES_FILE
    n = 0
    for seed in seeds:
        t0, c0 = time.perf_counter(), time.process_time()
        rec = rollout(env, source, seed, rcfg, perturb)
        files: list[str] = []
        want = cfg.record == "all" or (cfg.record == "failures" and not rec.success)
        if want and record_writer is not None:
            files = [str(p) for p in record_writer(rec, out / "records" / f"{cfg.task}_seed{seed}")]
        append_episode(path, episode_row(rec, time.perf_counter() - t0, files, time.process_time() - c0))
        n += 1
        if bar is not None:
            bar.update(1)
    env.close()
    return n


def _worker_main(
    cfg: EvalConfig, out: str, source_spec: dict, seeds: list[int], record_writer, profile: str
) -> None:
    die_with_parent()
    _run_seeds(cfg, Path(out), source_spec, seeds, record_writer, profile)


# ---------------------------------------------------------------------------------------------- driver


def uses_reconstructor(meta: dict) -> bool:
    """Whether a policy checkpoint's meta describes a variant that calls the reconstructor (the expert and
    do-nothing sources have no policy, so no meta)."""
    from gaudp.variants import get_variant

    if not meta.get("policy_kind"):
        return False
    return get_variant(str(meta.get("policy_kind")), str(meta.get("ablation", "none"))).uses_gaussians


def _identity(
    cfg: EvalConfig,
    source: str,
    ckpt: str | None,
    profile: str,
    uses_recon: bool = False,
    parameters: int | None = None,
) -> dict:
    """What an eval's episodes depend on; a resumed eval must match it (RESUME_KEYS). recon_dtype is the
    resolved dtype of GauDP's reconstructor blocks (None for policies without one); parameters the policy's
    count, so a checkpoint of another architecture at the same path is not resumed into."""
    recon_dtype = None
    if uses_recon:
        from gaudp.recon.model import resolve_trunk_dtype, trunk_dtype_name

        recon_dtype = trunk_dtype_name(resolve_trunk_dtype(cfg.recon_dtype, resolve_device(cfg.device)))
    return {
        "task": cfg.task,
        "source": source,
        "ckpt": str(Path(ckpt).resolve()) if ckpt else None,
        "robustness": list(cfg.robustness),
        "max_steps": cfg.max_steps,
        "step_cap": cfg.step_cap,
        "success_check": cfg.success_check,
        "profile": profile,
        "inference_steps": cfg.inference_steps,
        "recon_dtype": recon_dtype,
        "parameters": parameters,
    }


def _same_identity_value(key: str, old, new) -> bool:
    """Checkpoints compare by their place in their checkout, so a clone or worktree resumes the same eval."""
    if key == "ckpt" and old and new:
        return checkout_relative(old) == checkout_relative(new)
    if key == "parameters" and old is None:
        return True  # an eval begun before its identity carried the count
    return old == new


def evaluate(
    cfg: EvalConfig,
    out: str | os.PathLike,
    *,
    source: str = "policy",
    ckpt: str | os.PathLike | None = None,
    recon: str | os.PathLike | None = None,
    record_writer: RecordWriter | None = None,
    train_data: str | os.PathLike | None = None,
    progress: bool = True,
) -> EvalReport:
    """Evaluate `source` ("policy" with `ckpt`, "expert", "hold") on cfg.task over cfg.seeds; resumes `out`."""
    if source not in SOURCES:
        raise BadInputError(f"{source!r} is not one of {', '.join(SOURCES)}", field="source")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BadInputError(f"{out}: exists and is not a directory", field="out")
    notes: list[str] = []
    meta: dict[str, Any] = {}
    ckpt_dir = None
    if source == "policy":
        if ckpt is None:
            raise BadInputError(
                "a policy evaluation needs a policy checkpoint (or use --source expert|hold)", field="ckpt"
            )
        from gaudp.policy.checkpoint import recorded_recon_path

        ckpt_dir, meta = checked_checkpoint(ckpt, cfg.task)
        train, where = training_seeds(meta, ckpt_dir, train_data)
        if train is None:
            notes.append(
                f"{ckpt_dir}: no training seeds recorded; cannot check overlap (pass --train-data STORE)"
            )
        else:
            overlap = sorted(train & set(cfg.seeds))
            if overlap:
                msg = (
                    f"seeds {cfg.seed_start}-{cfg.seed_start + cfg.episodes - 1} overlap {len(overlap)} training "
                    f"seeds of {where} (e.g. {overlap[:5]}): these episodes are not held out"
                )
                warnings.warn(msg, stacklevel=2)
                notes.append("warning: " + msg)
        if uses_reconstructor(meta):
            rpath = recon or recorded_recon_path(meta, ckpt_dir)
            if not rpath or not Path(rpath).exists():
                raise BadInputError(
                    f"GauDP policy {ckpt_dir} needs its reconstructor checkpoint "
                    f"({'none recorded' if not rpath else f'{rpath} does not exist'}); pass one",
                    field="recon",
                )
    elif train_data is not None:
        raise BadInputError("only meaningful with --source policy", field="train_data")
    longest = None
    if cfg.step_cap is not None:
        if cfg.max_steps is not None:
            raise BadInputError("give a step limit or a step cap, not both", field="step_cap")
        if source != "policy":
            raise BadInputError("a step cap is a multiple of a policy's training demos", field="step_cap")
        store, cap_store = training_store(meta, ckpt_dir, train_data)
        if store is None:
            raise BadInputError(
                "a step cap is a multiple of the policy's longest training demo: pass --train-data STORE",
                field="step_cap",
            )
        if store.spec.task != cfg.task:
            raise BadInputError(
                f"{cap_store}: a store of {store.spec.task}, not of {cfg.task}", field="train_data"
            )
        limit, longest = cap_for_store(cfg.step_cap, store, cfg.task)
        cfg = replace(cfg, max_steps=limit)
        notes.append(
            f"step cap {cfg.step_cap:g} x the longest training demo ({longest} steps): "
            + (f"episodes stop at {limit} steps" if limit else "at or above the task's limit, which stands")
        )
    profile = cfg.profile or meta.get("profile") or meta.get("render_profile") or "fast"
    ident = _identity(
        cfg,
        source,
        str(ckpt_dir) if ckpt_dir else None,
        profile,
        uses_reconstructor(meta),
        _meta_parameters(meta) if ckpt_dir else None,
    )
    out.mkdir(parents=True, exist_ok=True)
    eval_file = out / EVAL_FILE
    if eval_file.exists():
        old = json.loads(eval_file.read_text()).get("identity", {})
        for k in RESUME_KEYS:
            if not _same_identity_value(k, old.get(k), ident.get(k)):
                raise MismatchError(
                    f"{out}: holds an eval with {k}={old.get(k)!r}, this run has {ident.get(k)!r}; "
                    "use a new output directory",
                    field="out",
                )
    atomic_write_json(
        eval_file, {"identity": ident, "config": to_dict(cfg), "package_versions": package_versions()}
    )

    path = out / EPISODES_FILE
    rows, dirty = read_episodes(path)
    if dirty:  # drop torn/duplicate lines so the file is again exactly the truth
        atomic_write_text(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    done = {int(r["seed"]) for r in rows}
    todo = [s for s in cfg.seeds if s not in done]
    source_spec = {
        "source": source,
        "task": cfg.task,
        "ckpt": str(ckpt_dir) if ckpt_dir else None,
        "recon": str(recon) if recon else None,
        "device": cfg.device,
        "record_gaussians": cfg.record != "none",
        "inference_steps": cfg.inference_steps,
        "recon_dtype": cfg.recon_dtype,
    }
    t0 = time.perf_counter()
    if todo:
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=cfg.episodes,
                initial=cfg.episodes - len(todo),
                desc=f"eval {cfg.task}",
                unit="ep",
                file=sys.stderr,
                dynamic_ncols=True,
            )
        workers = min(cfg.workers, len(todo))
        if workers == 1:
            _run_seeds(cfg, out, source_spec, todo, record_writer, profile, bar)
        else:
            _run_workers(cfg, out, source_spec, todo, record_writer, profile, workers, bar)
        if bar is not None:
            bar.close()
    rows, _ = read_episodes(path)
    wanted = set(cfg.seeds)
    rows = sorted((r for r in rows if int(r["seed"]) in wanted), key=lambda r: int(r["seed"]))
    if len(rows) != cfg.episodes:
        raise GaudpError(f"eval {out}: {len(rows)} of {cfg.episodes} episodes finished; rerun to resume")
    summary = build_summary(cfg, ident, rows, meta, ckpt_dir, notes, time.perf_counter() - t0)
    if longest is not None:
        summary |= {"longest_demo": longest, "step_cap_store": cap_store}
    atomic_write_json(out / RESULTS_FILE, summary)
    atomic_write_text(out / RESULTS_MD, results_markdown(summary))
    return EvalReport(out=out, summary=summary, new_episodes=len(todo), warnings=notes)


def _run_workers(cfg, out, source_spec, todo, record_writer, profile, workers, bar) -> None:
    ctx = mp.get_context("spawn")
    procs = [
        ctx.Process(
            target=_worker_main,
            args=(cfg, str(out), source_spec, todo[w::workers], record_writer, profile),
            daemon=True,
        )
        for w in range(workers)
    ]
    for p in procs:
        p.start()
    path = out / EPISODES_FILE
    try:
        while any(p.is_alive() for p in procs):
            time.sleep(0.5)
            if bar is not None:
                n = len(read_episodes(path)[0])
                bar.n = min(n, bar.total)
                bar.refresh()
        bad = [p.exitcode for p in procs if p.exitcode not in (0, None)]
        if bad:
            raise GaudpError(f"eval: {len(bad)} worker(s) exited with codes {bad}; rerun to resume")
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
                p.join()


def _train_info(ckpt_dir: Path | None) -> dict:
    """Training cost from the run directory next to the checkpoint (sum of step times in metrics.jsonl)."""
    if ckpt_dir is None:
        return {}
    for run in (ckpt_dir.parent.parent, ckpt_dir.parent):
        m = run / "metrics.jsonl"
        if m.is_file():
            from gaudp.training.metrics import MetricsLog

            rows = MetricsLog(m).records()
            total = sum(float(r.get("step_time_s", 0.0)) for r in rows)
            steps = max((int(r.get("step", 0)) for r in rows), default=0)
            return {"train_hours": total / 3600.0, "train_steps": steps, "run_dir": str(run)}
    return {}


def build_summary(
    cfg: EvalConfig,
    ident: dict,
    rows: list[dict],
    meta: dict,
    ckpt_dir: Path | None,
    notes: list[str],
    wall_s: float,
) -> dict:
    s = summarize_episodes(rows)
    info: dict[str, Any] = {
        **ident,
        "seed_start": cfg.seed_start,
        "seed_end": cfg.seed_start + cfg.episodes - 1,
        "policy_kind": meta.get("policy_kind", ident["source"]),
        "ablation": meta.get("ablation", "none"),
        "num_arms": meta.get("num_arms"),
        "image_size": meta.get("image_size"),
        "train_step": meta.get("step"),
        **s,
        "notes": notes,
        "eval_wall_s_this_run": wall_s,
        "device": str(resolve_device(cfg.device)) if ident["source"] == "policy" else "cpu",
        "package_versions": package_versions(),
    }
    if ckpt_dir is not None:  # the policy's parameter count is in the identity
        info.update(_train_info(ckpt_dir))
    return info


def _meta_parameters(meta: dict) -> int:
    """The policy's parameter count from its checkpoint's config (built on the meta device: no weights)."""
    import torch

    from gaudp.config import from_dict
    from gaudp.policy import PolicyConfig, build_policy, count_parameters

    with torch.device("meta"):
        return count_parameters(build_policy(from_dict(PolicyConfig, meta["config"])))


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def results_markdown(s: dict) -> str:
    lo, hi = s["wilson95"]
    calls = s.get("policy_calls_per_s")
    steps = s.get("mean_steps_to_success")
    rob = ", ".join(s.get("robustness") or []) or "none"
    head = "| task | source | episodes | success | 95% Wilson | mean steps to success | policy calls/s | robustness |"
    row = (
        f"| {s['task']} | {s['policy_kind']}{'' if s['ablation'] == 'none' else '/' + s['ablation']} | "
        f"{s['episodes']} (seeds {s['seed_start']}-{s['seed_end']}) | {s['successes']}/{s['episodes']} = "
        f"{_pct(s['success_rate'])} | [{_pct(lo)}, {_pct(hi)}] | {'-' if steps is None else f'{steps:.1f}'} | "
        f"{'-' if calls is None else f'{calls:.2f}'} | {rob} |"
    )
    lines = [head, "|" + "---|" * 8, row]
    if s.get("notes"):
        lines += ["", *[f"- {n}" for n in s["notes"]]]
    return "\n".join(lines) + "\n"


_SERVE_CACHE: dict[tuple, tuple] = {}


def rollout_record(
    ckpt: str,
    task: str,
    seed: int,
    device: str = "auto",
    recon: str | None = None,
    profile: str | None = None,
    max_steps: int | None = None,
) -> EpisodeRecord:
    """One recorded closed-loop episode of a checkpoint (what `gaudp-workbench serve --ckpt` shows).

    The policy and the rendering env are kept for the next call with the same arguments (the viewer asks
    for one seed after another; loading and the first render cost seconds each)."""
    from gaudp.sim import make_env

    key = (str(ckpt), task, device, str(recon), profile)
    if key not in _SERVE_CACHE:
        for old_env, _ in _SERVE_CACHE.values():
            old_env.close()
        _SERVE_CACHE.clear()
        source = build_source(
            {
                "source": "policy",
                "task": task,
                "ckpt": ckpt,
                "recon": recon,
                "device": device,
                "record_gaussians": True,
            }
        )
        _SERVE_CACHE[key] = (make_env(task, profile=profile or "fast", render=True), source)
    env, source = _SERVE_CACHE[key]
    return rollout(env, source, int(seed), RolloutConfig(max_steps=max_steps, record_frames=True))
