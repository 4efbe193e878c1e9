"""Where a rollout's actions come from: a trained policy, a replayed expert episode, or nothing at all.

The closed loop (gaudp/evaluate/rollout.py) only knows the `ActionSource` protocol, so the scripted
and do-nothing sources go through exactly the code a policy does; that is what lets the tests show
the loop and the success predicate are right before any policy is trained.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from gaudp.errors import BadInputError
from gaudp.evaluate.observation import GRIPPER_OPEN, policy_input_keys, policy_observation, policy_state
from gaudp.policy.diffusion import flush_denormals
from gaudp.types import ARM_ACTION_DIM, OBS_K, OBS_RGB


@dataclass
class Act:
    """One step's decision. action (A, 8); chunk (A, Ta, 8) when a new chunk was predicted at this step."""

    action: np.ndarray
    chunk: np.ndarray | None = None
    latency_s: float | None = None  # wall time of the policy call that predicted `chunk`
    gaussians: dict[str, np.ndarray] | None = None  # pixel-aligned field (V, H, W, ...) for display
    gaussians_world_from: np.ndarray | None = None  # (4, 4) world_from_<frame of the field>
    dispatched: dict[str, np.ndarray] | None = None  # "agent{i}/<channel>" -> (H, W[, C])
    chunk_end: bool = True  # the last action of a chunk (RoboFactory checks success only here)
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class ActionSource(Protocol):
    """reset(seed) once per episode, then act(obs) once per env step. `obs` is gaudp.sim.get_observation
    output (only {"qpos"} when `needs_observation` is False and no frames are recorded).

    A source that reads pictures may also say which it reads, so that a rollout that records no frames
    renders nothing else: `cameras` (the names it reads) and `observation_needed()` (whether the next
    act() reads this step's pictures; when False it gets only {"qpos"})."""

    name: str
    needs_observation: bool

    def reset(self, seed: int) -> None: ...

    def act(self, obs: dict) -> Act: ...


class HoldSource:
    """Do nothing: hold the pose the arms had after reset (the home pose) with grippers open."""

    name = "hold"
    needs_observation = False

    def __init__(self) -> None:
        self._hold: np.ndarray | None = None

    def reset(self, seed: int) -> None:
        self._hold = None

    def act(self, obs: dict) -> Act:
        if self._hold is None:
            q = np.asarray(obs["qpos"], np.float32)
            self._hold = np.concatenate([q[:, :7], np.full((q.shape[0], 1), GRIPPER_OPEN, np.float32)], 1)
        return Act(action=self._hold.copy())


class ReplaySource:
    """Replay a fixed action sequence (T, A*8), e.g. an expert episode's; after T steps hold the last action."""

    name = "replay"
    needs_observation = False

    def __init__(self, actions: np.ndarray, num_arms: int) -> None:
        a = np.asarray(actions, np.float32)
        if a.ndim != 2 or a.shape[1] != num_arms * ARM_ACTION_DIM or len(a) == 0:
            raise BadInputError(
                f"ReplaySource actions: expected (T, {num_arms * ARM_ACTION_DIM}), got {a.shape}"
            )
        self.actions = a.reshape(len(a), num_arms, ARM_ACTION_DIM)
        self._t = 0

    def reset(self, seed: int) -> None:
        self._t = 0

    def act(self, obs: dict) -> Act:
        a = self.actions[min(self._t, len(self.actions) - 1)]
        self._t += 1
        return Act(action=a.copy())


class ExpertReplaySource:
    """The task's scripted expert (gaudp.experts), planned on a private physics-only env for each seed and
    replayed open loop in the eval env: the upper bound the same eval code should report as ~100 %."""

    name = "expert"
    needs_observation = False

    def __init__(self, task: str) -> None:
        from gaudp.sim import check_task, make_env

        self.spec = check_task(task)
        self._env = make_env(task, render=False)
        self._replay: ReplaySource | None = None
        self.plan_reason = ""

    def reset(self, seed: int) -> None:
        from gaudp.experts.collect import run_expert

        run = run_expert(self._env, int(seed), save_states=False)
        self.plan_reason = run.reason
        acts = (
            run.actions
            if len(run.actions)
            else np.zeros((0, self.spec.num_arms * ARM_ACTION_DIM), np.float32)
        )
        self._replay = ReplaySource(acts, self.spec.num_arms) if len(acts) else None

    def act(self, obs: dict) -> Act:
        if self._replay is None:  # the planner failed before the first action: hold still
            q = np.asarray(obs["qpos"], np.float32)
            return Act(
                action=np.concatenate([q[:, :7], np.full((q.shape[0], 1), GRIPPER_OPEN, np.float32)], 1)
            )
        return self._replay.act(obs)


def check_inference_steps(cfg, n: int) -> int:
    """A denoising-step override for the policy `cfg` describes: a diffusion head and 1..T steps."""
    if cfg.head != "diffusion":
        raise BadInputError(
            f"{cfg.kind} expands its actions in one pass: it has no denoising steps", field="inference_steps"
        )
    n = int(n)
    if not 1 <= n <= cfg.diffusion.num_train_timesteps:
        raise BadInputError(
            f"expected 1..{cfg.diffusion.num_train_timesteps}, got {n}", field="inference_steps"
        )
    return n


class PolicySource:
    """A trained policy (diffusion or dense) in the loop through `select_action`: one call per Ta env steps.

    The observation is built by gaudp.evaluate.observation exactly as in training; the state's gripper entry
    is the last command this source issued. Sampling noise (a dense policy's state masks) comes from a
    generator seeded per episode, so a seed's rollout is reproducible. With `record_gaussians` a GauDP policy's reconstructed field and its
    dispatched grids are returned at each policy call (an extra reconstruction, not counted in latency).
    """

    needs_observation = True

    def __init__(
        self,
        policy,
        cameras: list[str],
        device: str | torch.device = "cpu",
        name: str = "policy",
        record_gaussians: bool = False,
        num_inference_steps: int | None = None,
    ) -> None:
        self.policy = policy
        self.cfg = policy.cfg
        self.cameras = list(cameras)
        if len(self.cameras) != self.cfg.num_arms:
            raise BadInputError(
                f"PolicySource cameras: expected {self.cfg.num_arms} agent cameras, got {self.cameras}"
            )
        self.device = torch.device(device)
        self.name = name
        self.keys = policy_input_keys(self.cfg)
        self.record_gaussians = (
            record_gaussians and self.cfg.uses_gaussians and policy.reconstructor is not None
        )
        if num_inference_steps is not None:  # select_action has no such argument: the config is what it reads
            self.cfg.diffusion.num_inference_steps = check_inference_steps(self.cfg, num_inference_steps)
        self._gen = torch.Generator()
        self._grip = np.full(self.cfg.num_arms, GRIPPER_OPEN)
        self._since_call = 0
        flush_denormals()  # subnormal slow paths cost a DDPM-100 call 4-7 % (gaudp.policy.diffusion)

    def reset(self, seed: int) -> None:
        self.policy.reset()
        self._gen = torch.Generator().manual_seed(int(seed))
        self._grip = np.full(self.cfg.num_arms, GRIPPER_OPEN)
        self._since_call = 0

    def observation(self, obs: dict) -> dict[str, torch.Tensor]:
        state = policy_state(obs["qpos"], self._grip)
        return policy_observation(obs, state, self.cameras, self.cfg.image_size, self.keys, self.device)

    def observation_needed(self) -> bool:
        """False on the steps whose observation no prediction reads (gaudp.policy's To-step history)."""
        return self.policy.observation_needed()

    def act(self, obs: dict) -> Act:
        o = self.observation(obs) if "cameras" in obs else None  # None: a step no prediction reads
        before = self.policy.last_chunk
        t0 = time.perf_counter()
        a = self.policy.select_action(o, self._gen)
        a = a.detach().float().cpu().numpy()[0]
        dt = time.perf_counter() - t0
        A, ta = self.cfg.num_arms, self.cfg.n_action_steps
        action = a.reshape(A, ARM_ACTION_DIM)
        self._grip = action[:, -1].astype(np.float64)
        out = Act(action=action)
        if self.policy.last_chunk is not before:
            self._since_call = 0
            chunk = self.policy.last_chunk.detach().float().cpu().numpy()[0]  # (Ta, A*8)
            out.chunk = chunk.reshape(ta, A, ARM_ACTION_DIM).transpose(1, 0, 2).copy()
            out.latency_s = dt
            if self.record_gaussians:
                self._add_gaussians(out, o, obs)
        self._since_call += 1
        out.chunk_end = self._since_call >= ta
        return out

    @torch.no_grad()
    def _add_gaussians(self, out: Act, o: dict, obs: dict) -> None:
        """The step's field for the 3-D view (view 0's frame, placed in the world by view 0's camera pose,
        for display only) and each agent's dispatched grid in the policy's own dispatch frame."""
        from gaudp.policy.dispatch import dispatch, grids_to_size, resize_for_recon

        images, K = resize_for_recon(self.policy.reconstructor, o[OBS_RGB], o[OBS_K])
        field = self.policy.reconstructor(images, K)
        grids = grids_to_size(dispatch(field, self.cfg.variant.frame), self.cfg.image_size)
        f = {k: v[0] for k, v in field.to_numpy().items()}  # (V, h, w, ...)
        out.gaussians = {
            "means": f["means"].copy(),
            "opacities": f["opacities"].copy(),
            "scales": f["scales"].copy(),
            "quats": f["quats"].copy(),
            "colors": np.clip(f["colors"], 0, 1),
        }
        out.gaussians_world_from = np.asarray(obs["cameras"][self.cameras[0]]["world_from_cam"], np.float64)
        g = grids[0].permute(0, 2, 3, 1).float().cpu().numpy()  # (V, H, W, 14)
        out.dispatched = {}
        for i in range(g.shape[0]):
            out.dispatched[f"agent{i}/colour"] = np.clip(g[i, ..., 11:14], 0, 1)
            out.dispatched[f"agent{i}/depth"] = g[i, ..., 2].copy()  # z in agent i's dispatch frame
            out.dispatched[f"agent{i}/opacity"] = g[i, ..., 3].copy()
            out.dispatched[f"agent{i}/scale"] = np.exp(g[i, ..., 4:7])
            out.dispatched[f"agent{i}/position"] = g[i, ..., 0:3].copy()
        out.info["gaussians_model"] = "finetuned"
