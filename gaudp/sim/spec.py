"""Plain descriptions of a task: arms, cameras and limits (RoboFactory's numbers)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gaudp.errors import BadInputError

# RoboFactory's home pose H.
HOME_QPOS = (0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4, 0.04, 0.04)


def home_with(j4: float | None = None) -> tuple[float, ...]:
    """H with panda_joint4 (index 3) replaced, as PlaceFood and TakePhoto's arm 3 do."""
    q = list(HOME_QPOS)
    if j4 is not None:
        q[3] = j4
    return tuple(q)


@dataclass(frozen=True)
class ArmSpec:
    """One Panda: base position on the table top, base yaw (degrees about +z) and initial qpos (9)."""

    p: tuple[float, float, float]
    yaw_deg: float
    qpos: tuple[float, ...] = HOME_QPOS


@dataclass(frozen=True)
class CamSpec:
    """A static world camera: either look_at (eye -> target) or a SAPIEN pose (p, q wxyz; x forward, z up)."""

    uid: str
    eye: tuple[float, float, float] | None = None
    target: tuple[float, float, float] | None = None
    p: tuple[float, float, float] | None = None
    q: tuple[float, float, float, float] | None = None
    near: float = 0.01
    far: float = 10.0
    fovy: float = np.pi / 2

    def __post_init__(self) -> None:
        if (self.eye is None) == (self.p is None):
            raise ValueError(f"CamSpec {self.uid}: give exactly one of eye/target or p/q")


@dataclass(frozen=True)
class TaskSpec:
    """What callers need to know about a task without building it."""

    id: str
    num_arms: int
    max_episode_steps: int
    sim_freq: int
    control_freq: int
    camera_names: tuple[str, ...]
    description: str
    arms: tuple[ArmSpec, ...] = field(default=(), repr=False)
    cameras: tuple[CamSpec, ...] = field(default=(), repr=False)
    label: str = ""  # the paper's column name, e.g. "Lift Barrier (2)"
    robofactory_length: str = ""  # RoboFactory's expert episode length, measured or estimated
    paper_success: dict[str, int] = field(default_factory=dict, repr=False, compare=False, hash=False)

    @property
    def agent_names(self) -> tuple[str, ...]:
        return tuple(f"panda-{i}" for i in range(self.num_arms))


def make_spec(
    id: str,
    max_episode_steps: int,
    sim_freq: int,
    arms,
    cameras,
    description: str,
    label: str = "",
    robofactory_length: str = "",
    paper_success: dict[str, int] | None = None,
) -> TaskSpec:
    arms, cameras = tuple(arms), tuple(cameras)
    return TaskSpec(
        id=id,
        num_arms=len(arms),
        max_episode_steps=max_episode_steps,
        sim_freq=sim_freq,
        control_freq=20,
        camera_names=tuple(c.uid for c in cameras),
        description=description,
        arms=arms,
        cameras=cameras,
        label=label or id,
        robofactory_length=robofactory_length,
        paper_success=dict(paper_success or {}),
    )


def agent_cams(*looks, near: float = 0.01, far: float = 10.0, global_pose=None) -> list[CamSpec]:
    """head_camera_agent{i} from (eye, target) pairs, plus head_camera_global from (p, q)."""
    cams = [
        CamSpec(f"head_camera_agent{i}", eye=e, target=t, near=near, far=far)
        for i, (e, t) in enumerate(looks)
    ]
    if global_pose is not None:
        gp = global_pose
        if len(gp) == 2 and len(gp[0]) == 3 and len(gp[1]) == 4:
            cams.append(CamSpec("head_camera_global", p=gp[0], q=gp[1], near=near, far=far))
        else:
            cams.append(CamSpec("head_camera_global", eye=gp[0], target=gp[1], near=near, far=far))
    return cams


SEED_LIMIT = 2**32  # numpy's seeds: 0 <= seed < 2**32


def expert_seed_budget(episodes: int) -> int:
    """How many seeds an expert run may try for `episodes` successes (some seeds fail): the seeds a store
    collected from seed s can use are s .. s + this - 1, which evaluation and held-out seeds must avoid."""
    return 2 * episodes + 20


def check_seed(seed: int, field: str = "seed", count: int = 1) -> int:
    """Refuse, naming its field, a seed (or the run of `count` seeds from it) numpy cannot seed an episode with."""
    seed = int(seed)
    if seed < 0 or seed + max(count, 1) > SEED_LIMIT:
        span = "" if count <= 1 else f" (and the {count - 1} after it)"
        raise BadInputError(
            f"{seed}{span} is not a valid episode seed; expected 0 <= seed < {SEED_LIMIT}", field=field
        )
    return seed
