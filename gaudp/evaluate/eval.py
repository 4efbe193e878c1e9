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
import os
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
from gaudp.evaluate.policy_source import (
    build_source,
    checked_checkpoint,
    policy_parameters,
    uses_reconstructor,
)
from gaudp.evaluate.robustness import check_perturbations, make_perturbation
from gaudp.evaluate.rollout import SUCCESS_CHECKS, RolloutConfig, rollout
from gaudp.evaluate.step_cap import cap_for_store, check_step_cap
from gaudp.evaluate.summary import build_summary, results_markdown
from gaudp.evaluate.training_data import training_seeds, training_store
from gaudp.io import (
    atomic_write_json,
    atomic_write_text,
    checkout_relative,
    die_with_parent,
    package_versions,
)
from gaudp.types import EpisodeRecord
from gaudp.workers import episode_bar, run_workers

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
        from gaudp.training.device import resolve_device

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
        ckpt_dir, meta = _checked_policy(cfg, ckpt, recon, train_data, notes)
    elif train_data is not None:
        raise BadInputError("only meaningful with --source policy", field="train_data")
    cap_info: dict[str, Any] = {}
    if cfg.step_cap is not None:
        cfg, cap_info = _capped(cfg, source, meta, ckpt_dir, train_data, notes)
    profile = cfg.profile or meta.get("profile") or meta.get("render_profile") or "fast"
    ident = _identity(
        cfg,
        source,
        str(ckpt_dir) if ckpt_dir else None,
        profile,
        uses_reconstructor(meta),
        policy_parameters(meta) if ckpt_dir else None,
    )
    _claim(out, cfg, ident)
    todo = _repair_and_seeds_left(out, cfg)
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
        bar = episode_bar(cfg.episodes, cfg.episodes - len(todo), f"eval {cfg.task}") if progress else None
        workers = min(cfg.workers, len(todo))
        if workers == 1:
            _run_seeds(cfg, out, source_spec, todo, record_writer, profile, bar)
        else:
            _run_workers(cfg, out, source_spec, todo, record_writer, profile, workers, bar)
        if bar is not None:
            bar.close()
    rows, _ = read_episodes(out / EPISODES_FILE)
    wanted = set(cfg.seeds)
    rows = sorted((r for r in rows if int(r["seed"]) in wanted), key=lambda r: int(r["seed"]))
    if len(rows) != cfg.episodes:
        raise GaudpError(f"eval {out}: {len(rows)} of {cfg.episodes} episodes finished; rerun to resume")
    summary = build_summary(cfg, ident, rows, meta, ckpt_dir, notes, time.perf_counter() - t0) | cap_info
    atomic_write_json(out / RESULTS_FILE, summary)
    atomic_write_text(out / RESULTS_MD, results_markdown(summary))
    return EvalReport(out=out, summary=summary, new_episodes=len(todo), warnings=notes)


def _checked_policy(
    cfg: EvalConfig,
    ckpt: str | os.PathLike | None,
    recon: str | os.PathLike | None,
    train_data: str | os.PathLike | None,
    notes: list[str],
) -> tuple[Path, dict]:
    """(checkpoint dir, meta) of the policy to evaluate, refused before any episode runs when it is not one of
    cfg.task or its reconstructor is missing; a note (and a warning) when the seeds are not held out."""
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
    elif overlap := sorted(train & set(cfg.seeds)):
        msg = (
            f"seeds {cfg.seed_start}-{cfg.seed_start + cfg.episodes - 1} overlap {len(overlap)} training "
            f"seeds of {where} (e.g. {overlap[:5]}): these episodes are not held out"
        )
        warnings.warn(msg, stacklevel=3)
        notes.append("warning: " + msg)
    if uses_reconstructor(meta):
        rpath = recon or recorded_recon_path(meta, ckpt_dir)
        if not rpath or not Path(rpath).exists():
            raise BadInputError(
                f"GauDP policy {ckpt_dir} needs its reconstructor checkpoint "
                f"({'none recorded' if not rpath else f'{rpath} does not exist'}); pass one",
                field="recon",
            )
    return ckpt_dir, meta


def _capped(
    cfg: EvalConfig,
    source: str,
    meta: dict,
    ckpt_dir: Path | None,
    train_data: str | os.PathLike | None,
    notes: list[str],
) -> tuple[EvalConfig, dict]:
    """cfg with max_steps at its step cap (cfg.step_cap x the longest demo of the policy's training store), and
    what results.json records of the cap."""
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
    notes.append(
        f"step cap {cfg.step_cap:g} x the longest training demo ({longest} steps): "
        + (f"episodes stop at {limit} steps" if limit else "at or above the task's limit, which stands")
    )
    return replace(cfg, max_steps=limit), {"longest_demo": longest, "step_cap_store": cap_store}


def _claim(out: Path, cfg: EvalConfig, ident: dict) -> None:
    """Write OUT/eval.json, refusing a directory that holds an eval of something else (RESUME_KEYS)."""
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


def _repair_and_seeds_left(out: Path, cfg: EvalConfig) -> list[int]:
    """cfg's seeds with no finished episode in OUT/episodes.jsonl, after rewriting the file without torn or
    duplicate lines so it is again exactly the truth."""
    path = out / EPISODES_FILE
    rows, dirty = read_episodes(path)
    if dirty:
        atomic_write_text(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    done = {int(r["seed"]) for r in rows}
    return [s for s in cfg.seeds if s not in done]


def _run_workers(cfg, out, source_spec, todo, record_writer, profile, workers, bar) -> None:
    path = out / EPISODES_FILE

    def poll() -> None:
        if bar is not None:
            bar.n = min(len(read_episodes(path)[0]), bar.total)
            bar.refresh()

    args = [(cfg, str(out), source_spec, todo[w::workers], record_writer, profile) for w in range(workers)]
    run_workers("eval", _worker_main, args, poll)
