"""The simulator: RoboFactory's six multi-arm tasks rebuilt on ManiSkill 3 from primitive shapes.

    from gaudp.sim import TASKS, make_env, get_observation
    env = make_env("LiftBarrier-rf", profile="fast", seed=0)
    obs = get_observation(env)            # per camera rgb / depth / K / world_from_cam, plus qpos (A, 9)
    env.step({"panda-0": a0, "panda-1": a1})   # 7 absolute joint targets + gripper in [-1, 1] per arm

`render=False` builds the env without a renderer (planning only); states from env.get_state_dict() can be
replayed into a rendering env with set_state_dict() to make pictures later.
"""

from __future__ import annotations

import gymnasium as gym
import torch

from gaudp.choices import SIM_BACKENDS
from gaudp.errors import BadInputError
from gaudp.sim.base import RoboFactoryEnv
from gaudp.sim.observe import get_cameras, get_observation, get_qpos
from gaudp.sim.profiles import PROFILES, RenderProfile, get_profile
from gaudp.sim.spec import TaskSpec, check_seed
from gaudp.sim.tasks import TASK_MODULES

TASKS: dict[str, TaskSpec] = {m.SPEC.id: m.SPEC for m in TASK_MODULES}
# the file name of each task, which its expert solution shares (gaudp.experts.solutions)
TASK_FILES: dict[str, str] = {m.SPEC.id: m.__name__.rsplit(".", 1)[-1] for m in TASK_MODULES}


__all__ = [
    "PROFILES",
    "SIM_BACKENDS",
    "TASKS",
    "TASK_FILES",
    "RenderProfile",
    "RoboFactoryEnv",
    "TaskSpec",
    "check_seed",
    "check_task",
    "get_cameras",
    "get_observation",
    "get_profile",
    "get_qpos",
    "make_env",
    "set_solved",
]


def check_task(task_id: str) -> TaskSpec:
    if task_id not in TASKS:
        raise BadInputError(f"unknown task id {task_id!r}; valid: {', '.join(TASKS)}", field="task")
    return TASKS[task_id]


def _sim_backend(sim_backend: str) -> str:
    if sim_backend not in SIM_BACKENDS:
        raise BadInputError(f"sim_backend: {sim_backend!r} is not one of {', '.join(SIM_BACKENDS)}")
    if sim_backend == "auto":
        sim_backend = "gpu" if torch.cuda.is_available() else "cpu"
    return "physx_cuda" if sim_backend == "gpu" else "physx_cpu"


def make_env(
    task_id: str,
    profile: str | RenderProfile = "fast",
    render: bool = True,
    seed: int | None = None,
    sim_backend: str = "cpu",
    width: int | None = None,
    height: int | None = None,
    **kwargs,
):
    """Build (and, with a seed, reset) one env of `task_id`. Returns the unwrapped-compatible gym env.

    profile: "fast" | "paper" or a RenderProfile; width/height override its resolution (same fov).
    render=False: no renderer at all (obs_mode "none", render_backend "none"), for fast planning.
    sim_backend: "cpu" | "gpu" | "auto" (gpu when CUDA is available). Extra kwargs go to gym.make.
    """
    spec = check_task(task_id)
    if seed is not None:
        check_seed(seed)
    prof = get_profile(profile)
    if width is not None or height is not None:
        prof = prof.with_size(width or prof.width, height or prof.height)
    backend = _sim_backend(sim_backend)
    # rebuild the scene at every reset (~0.4 s): a reused PhysX scene carries solver state between episodes, so a
    # seed's episode depended on which seeds the process ran before (resumed collection / eval differed ~1e-3 rad)
    kwargs.setdefault("reconfiguration_freq", 1)
    render_backend = ("gpu" if backend == "physx_cuda" else "cpu") if render else "none"
    env = gym.make(
        spec.id,
        obs_mode="none",
        control_mode="pd_joint_pos",
        render_profile=prof,
        sim_backend=backend,
        render_backend=render_backend,
        num_envs=1,
        **kwargs,
    )
    if seed is not None:
        env.reset(seed=int(seed))
    return env


def set_solved(env) -> dict:
    """Put the objects of `env` straight into a solved configuration (tests); returns env.evaluate()."""
    u = env.unwrapped
    u.set_solved()
    return u.evaluate()
