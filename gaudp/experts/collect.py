"""Expert collection: run the solution per seed, keep successes, publish each into the episode store.

Two ways to get pictures, chosen by `CollectConfig.two_pass`:
- one pass: a rendering env; every step renders all cameras before the action is taken;
- two passes (default, measured faster in benchmarks/collect_speed.py): plan and simulate with no renderer
  at all while saving the env state before every action, then, only for successful episodes, replay the
  saved states into a rendering env and capture the cameras. Failed seeds never cost a render.

Resumability comes from the store (gaudp/data/store.py): an episode appears only after it is complete,
failed seeds are remembered in the manifest, and a restarted run skips every seed already tried. Workers
are separate processes on disjoint seed shards (seed_start + w + k * workers) publishing into the same
store under its commit lock; the coordinator draws the progress bar from the manifest.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gaudp.config import register_presets
from gaudp.data.store import Episode, EpisodeStore, StoreSpec
from gaudp.errors import BadInputError
from gaudp.experts.executor import GRIPPER_OPEN, LockstepExecutor, PlanFailed
from gaudp.experts.planner import ARM_DOF, MultiArmPlanner
from gaudp.experts.solutions import solution_for
from gaudp.io import die_with_parent
from gaudp.workers import episode_bar, run_workers


@dataclass
class CollectConfig:
    """What `gaudp-workbench collect` runs. `max_seeds` bounds the seeds tried (None: gaudp.sim.spec.expert_seed_budget)."""

    task: str = "TwoRobotsStackCube-rf"
    episodes: int = 50
    profile: str = "fast"
    workers: int = 1
    seed_start: int = 0
    two_pass: bool = True
    max_seeds: int | None = None

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise BadInputError(
                f"expected a positive number of episodes, got {self.episodes}", field="episodes"
            )
        if self.workers < 1:
            raise BadInputError(f"expected >= 1, got {self.workers}", field="workers")
        from gaudp.sim.spec import check_seed

        check_seed(self.seed_start, "seed_start", self.seed_budget)
        if self.max_seeds is not None and self.max_seeds < self.episodes:
            raise BadInputError(f"max_seeds: expected >= episodes ({self.episodes}), got {self.max_seeds}")

    @property
    def seed_budget(self) -> int:
        from gaudp.sim.spec import expert_seed_budget

        return self.max_seeds if self.max_seeds is not None else expert_seed_budget(self.episodes)

    def seeds(self, worker: int = 0) -> range:
        """This worker's shard of the seed budget."""
        return range(self.seed_start + worker, self.seed_start + self.seed_budget, self.workers)


register_presets(
    CollectConfig,
    {
        "tiny": CollectConfig(episodes=2),
        "cpu": CollectConfig(episodes=50),
        "paper": CollectConfig(episodes=150, profile="paper"),
    },
)


@dataclass
class ExpertRun:
    """One expert episode from the planning pass. T steps, A arms."""

    seed: int
    success: bool
    length: int
    actions: np.ndarray  # (T, A*8)
    state: np.ndarray  # (T, A*8) 7 measured arm joints + gripper command in effect
    qpos: np.ndarray  # (T, A, 9)
    env_states: list[dict] = field(default_factory=list)  # env.get_state_dict() before each action
    frames: list[dict] = field(default_factory=list)  # one-pass mode: get_observation() before each action
    reason: str = ""
    timings: dict[str, float] = field(default_factory=dict)


def run_expert(env, seed: int, *, save_states: bool = True, render: bool = False) -> ExpertRun:
    """Reset `env` to `seed` and run the task's expert; record what comes before each action."""
    from gaudp.sim import get_observation, get_qpos

    u = env.unwrapped
    t0 = time.perf_counter()
    env.reset(seed=int(seed))
    t_reset = time.perf_counter() - t0
    planner = MultiArmPlanner(u.agent.agents)
    A = len(planner)
    acts, states, qposes, env_states, frames = [], [], [], [], []
    last_grip = np.full(A, GRIPPER_OPEN)
    render_s = 0.0

    def on_step(action: dict) -> None:
        nonlocal render_s
        q = get_qpos(env)
        qposes.append(q)
        states.append(np.concatenate([np.concatenate([q[i, :ARM_DOF], [last_grip[i]]]) for i in range(A)]))
        a = np.concatenate([action[k] for k in ex.uids])
        acts.append(a)
        last_grip[:] = a.reshape(A, 8)[:, 7]
        if save_states:
            env_states.append(_to_numpy(u.get_state_dict()))
        if render:
            t = time.perf_counter()
            frames.append(get_observation(env))
            render_s += time.perf_counter() - t

    spec = u.SPEC
    ex = LockstepExecutor(env, planner, on_step=on_step, max_steps=spec.max_episode_steps)
    reason = ""
    t1 = time.perf_counter()
    try:
        solution_for(spec.id)(u, ex)
    except PlanFailed as e:
        reason = str(e)
    total = time.perf_counter() - t1
    success = (not reason) and bool(_np(u.evaluate()["success"]).reshape(-1)[0])
    if not reason and not success:
        reason = "task predicate false at the end"
    T = len(acts)
    return ExpertRun(
        seed=int(seed),
        success=success,
        length=T,
        actions=np.asarray(acts, np.float32).reshape(T, A * 8),
        state=np.asarray(states, np.float32).reshape(T, A * 8),
        qpos=np.asarray(qposes, np.float32).reshape(T, A, 9),
        env_states=env_states,
        frames=frames,
        reason=reason,
        timings={
            "reset_s": t_reset,
            "plan_s": planner.plan_time_s,
            "physics_s": ex.step_time_s,
            "render_s": render_s,
            "expert_total_s": total,
        },
    )


def render_states(render_env, run: ExpertRun) -> list[dict]:
    """Second pass: replay the saved states into a rendering env and capture every camera."""
    from gaudp.sim import get_observation

    u = render_env.unwrapped
    render_env.reset(seed=run.seed)
    frames = []
    for st in run.env_states:
        u.set_state_dict(_to_torch(st))
        frames.append(get_observation(render_env))
    return frames


def to_episode(run: ExpertRun, frames: list[dict], meta: dict[str, Any]) -> Episode:
    cams = list(frames[0]["cameras"])
    stack = lambda cam, key, dt: np.stack([f["cameras"][cam][key] for f in frames]).astype(dt)  # noqa: E731
    return Episode(
        seed=run.seed,
        success=run.success,
        rgb={c: stack(c, "rgb", np.uint8) for c in cams},
        depth={c: stack(c, "depth", np.float32) for c in cams},
        K={c: stack(c, "K", np.float32) for c in cams},
        world_from_cam={c: stack(c, "world_from_cam", np.float32) for c in cams},
        qpos=run.qpos,
        state=run.state,
        action=run.actions,
        meta=meta,
    )


def store_spec(task: str, profile: str) -> StoreSpec:
    """The spec a store of `task` at `profile` must have (read from the task spec, no env built)."""
    from gaudp.sim import check_task, get_profile

    spec = check_task(task)
    pr = get_profile(profile)
    cams = {c: (pr.height, pr.width) for c in spec.camera_names}
    agent_cams = [c for c in spec.camera_names if "global" not in c][: spec.num_arms]
    return StoreSpec(task, pr.name, spec.num_arms, cams, agent_cams)


class _Worker:
    """Envs of one worker process, built once and reused for every seed."""

    def __init__(self, cfg: CollectConfig):
        from gaudp.sim import make_env

        self.cfg = cfg
        self.plan_env = make_env(cfg.task, cfg.profile, render=not cfg.two_pass)
        self.render_env = make_env(cfg.task, cfg.profile, render=True) if cfg.two_pass else self.plan_env

    def episode(self, seed: int) -> tuple[ExpertRun, Episode | None]:
        cfg = self.cfg
        run = run_expert(self.plan_env, seed, save_states=cfg.two_pass, render=not cfg.two_pass)
        if not run.success:
            return run, None
        if cfg.two_pass:
            t = time.perf_counter()
            frames = render_states(self.render_env, run)
            run.timings["render_s"] = time.perf_counter() - t
        else:
            frames = run.frames
        meta = {"timings": {k: round(v, 4) for k, v in run.timings.items()}, "two_pass": cfg.two_pass}
        return run, to_episode(run, frames, meta)


def _worker_main(cfg: CollectConfig, out: str, worker: int) -> None:
    die_with_parent()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    store = EpisodeStore.open(out)
    w = _Worker(cfg)
    for seed in cfg.seeds(worker):
        store.refresh()
        if len(store) >= cfg.episodes:
            return
        _try_seed(w, store, seed, cfg.episodes)


@dataclass
class CollectReport:
    stored: int  # episodes in the store at the end
    new: int  # stored by this run
    failed_total: int  # failed expert seeds recorded in the store
    failed_new: int
    seconds: float
    path: str
    exhausted: bool  # the seed budget ran out before `episodes` successes


def collect(cfg: CollectConfig, out: str | os.PathLike, progress: bool = True) -> CollectReport:
    """Collect until the store at `out` holds cfg.episodes successful episodes (resumes an existing one)."""
    from filelock import FileLock, Timeout

    out = Path(out)
    spec = store_spec(cfg.task, cfg.profile)  # validates task and profile before anything is touched
    store = EpisodeStore.create_or_open(out, spec)
    writer = FileLock(str(out / ".writer.lock"))
    try:
        writer.acquire(timeout=0)
    except Timeout:
        raise BadInputError(f"{out}: another collection is writing to this store", field="out") from None
    try:
        store.clean()
        start_n, start_f = len(store), len(store.failed)
        t0 = time.perf_counter()
        bar = _bar(cfg, start_n, progress)
        if len(store) < cfg.episodes:
            if cfg.workers == 1:
                _run_inline(cfg, store, bar)
            else:
                _run_workers(cfg, out, store, bar)
        store.refresh()
        if bar is not None:
            _update_bar(bar, store)
            bar.close()
        return CollectReport(
            stored=len(store),
            new=len(store) - start_n,
            failed_total=len(store.failed),
            failed_new=len(store.failed) - start_f,
            seconds=time.perf_counter() - t0,
            path=str(out),
            exhausted=len(store) < cfg.episodes,
        )
    finally:
        writer.release()


def _bar(cfg: CollectConfig, initial: int, progress: bool):
    return episode_bar(cfg.episodes, initial, f"collect {cfg.task}") if progress else None


def _update_bar(bar, store: EpisodeStore) -> None:
    bar.n = min(len(store), bar.total)
    bar.set_postfix(failed=len(store.failed), refresh=False)
    bar.refresh()


def _try_seed(w: _Worker, store: EpisodeStore, seed: int, episodes: int) -> None:
    """Run the expert on `seed` unless it was tried; store the episode, or the failure with its reason."""
    if seed in store.tried_seeds():
        return
    run, ep = w.episode(seed)
    if ep is None:
        store.record_failure(seed, reason=run.reason, length=run.length)
    else:
        store.write_episode(ep, max_episodes=episodes)


def _run_inline(cfg: CollectConfig, store: EpisodeStore, bar) -> None:
    w = _Worker(cfg)
    for seed in cfg.seeds(0):
        if len(store) >= cfg.episodes:
            break
        _try_seed(w, store, seed, cfg.episodes)
        if bar is not None:
            _update_bar(bar, store)


def _run_workers(cfg: CollectConfig, out: Path, store: EpisodeStore, bar) -> None:
    def poll() -> None:
        store.refresh()
        if bar is not None:
            _update_bar(bar, store)

    run_workers("collect", _worker_main, [(cfg, str(out), w) for w in range(cfg.workers)], poll)


def _np(x) -> np.ndarray:
    import torch

    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _to_numpy(d):
    if isinstance(d, dict):
        return {k: _to_numpy(v) for k, v in d.items()}
    return _np(d).copy()


def _to_torch(d):
    import torch

    if isinstance(d, dict):
        return {k: _to_torch(v) for k, v in d.items()}
    return torch.as_tensor(d)
