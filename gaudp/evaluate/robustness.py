"""Robustness perturbations applied right after reset, seeded per episode (the paper's appendix test,
after RoboTwin 2.0: random lighting, distractor objects; plus camera jitter for the agent cameras).

Each perturbation keeps the env's original values (lights, camera poses) the first time it runs and
perturbs from those every episode, so episodes do not drift and one seed always gives one scene.
Distractors are built once per env (primitive shapes, fixed set) and re-placed every episode on free
table area: outside every task object's footprint (collision AABB + margin) and away from arm bases.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from gaudp.choices import PERTURBATIONS
from gaudp.errors import BadInputError

LIGHT_INTENSITY = (0.35, 1.6)  # multiplies every light's colour
LIGHT_TINT = 0.35  # per-channel colour change up to this fraction
LIGHT_TILT_DEG = 35.0  # direction change of each directional light
NUM_DISTRACTORS = 10  # the paper's appendix: ten distractor objects near the targets
DISTRACTOR_REGION = ((-0.45, 0.45), (-0.55, 0.55))  # table-top x, y (m) seen by the agent cameras
DISTRACTOR_MARGIN = 0.03
BASE_CLEARANCE = 0.3
JITTER_DEG = 3.0
JITTER_M = 0.02


def check_perturbations(names: Sequence[str]) -> tuple[str, ...]:
    """Validate flag values; an unknown one is a one-line error listing the valid ones."""
    out = []
    for n in names:
        if n not in PERTURBATIONS:
            raise BadInputError(
                f"unknown perturbation {n!r}; valid: {', '.join(PERTURBATIONS)}", field="robustness"
            )
        if n not in out:
            out.append(n)
    return tuple(out)


def _rng(seed: int, salt: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), 7_919, salt])


def _random_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """A wxyz quaternion of a rotation about a random axis by an angle uniform in [0, max_deg]."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.deg2rad(rng.uniform(0.0, max_deg))
    return np.concatenate([[np.cos(ang / 2)], np.sin(ang / 2) * axis])


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _per_scene(u, key: str, build):
    """A value cached on the env for the current scene build only. gaudp.sim rebuilds the scene at every
    reset (reconfiguration_freq=1), which destroys lights, actors and cameras; a handle kept from an
    earlier build would dangle (AttributeError or a segfault in SAPIEN)."""
    scene = u.scene.sub_scenes[0]
    cached = getattr(u, key, None)
    if cached is None or cached[0] is not scene:
        cached = (scene, build())
        setattr(u, key, cached)
    return cached[1]


def perturb_lighting(env, seed: int) -> dict:
    """Scale and tint every light's colour, tilt each directional light, scale the ambient light."""
    import sapien

    u = env.unwrapped
    rs = u.scene.sub_scenes[0].render_system
    orig = _per_scene(
        u,
        "_gaudp_eval_lights",
        lambda: {
            "ambient": np.asarray(rs.ambient_light, np.float64).copy(),
            "lights": [
                (lt, np.asarray(lt.color, np.float64).copy(), lt.entity.pose)
                for lt in rs.lights
                if lt.entity is not None
            ],
        },
    )
    rng = _rng(seed, 1)
    scale = float(rng.uniform(*LIGHT_INTENSITY))
    tint = 1.0 - LIGHT_TINT * rng.uniform(0.0, 1.0, 3)
    for light, color, pose in orig["lights"]:
        light.set_color(list(np.clip(color * scale * tint, 0.0, None)))
        q = _qmul(_random_rotation(rng, LIGHT_TILT_DEG), np.asarray(pose.q, np.float64))
        light.entity.set_pose(sapien.Pose(p=pose.p, q=q / np.linalg.norm(q)))
    amb = np.clip(orig["ambient"] * rng.uniform(0.5, 1.5) * tint, 0.0, None)
    rs.ambient_light = list(amb)
    return {"light_scale": scale, "light_tint": tint.tolist(), "ambient": amb.tolist()}


def _build_distractors(u) -> list:
    """A fixed set of primitive actors (dynamic, light), built once per env after the task scene."""
    import sapien

    rng = np.random.default_rng(12_345)
    out = []
    for i in range(NUM_DISTRACTORS):
        b = u.scene.create_actor_builder()
        color = [*rng.uniform(0.1, 0.95, 3).tolist(), 1.0]
        mat = sapien.render.RenderMaterial(base_color=color)
        kind = ("box", "sphere", "capsule")[i % 3]
        if kind == "box":
            half = rng.uniform(0.015, 0.035, 3)
            b.add_box_collision(half_size=half.tolist())
            b.add_box_visual(half_size=half.tolist(), material=mat)
            radius, height = float(np.linalg.norm(half[:2])), float(half[2])
        elif kind == "sphere":
            r = float(rng.uniform(0.015, 0.03))
            b.add_sphere_collision(radius=r)
            b.add_sphere_visual(radius=r, material=mat)
            radius, height = r, r
        else:
            r, hl = float(rng.uniform(0.012, 0.02)), float(rng.uniform(0.02, 0.04))
            b.add_capsule_collision(radius=r, half_length=hl)
            b.add_capsule_visual(radius=r, half_length=hl, material=mat)
            radius, height = hl + r, r  # lies along its local x on the table
        b.initial_pose = sapien.Pose(p=[0.0, 0.0, -2.0 - i])
        actor = b.build(name=f"eval_distractor_{i}")
        out.append((actor, radius, height))
    return out


def _footprints(u) -> list[tuple[np.ndarray, np.ndarray]]:
    """xy AABBs (lo, hi) of every task object, in the world."""
    boxes = []
    for actor in u.objects.values():
        try:
            mesh = actor.get_first_collision_mesh(to_world_frame=True)
        except Exception:  # noqa: BLE001 - an actor without collision shapes has no footprint
            mesh = None
        if mesh is None:
            continue
        b = np.asarray(mesh.bounds)
        boxes.append((b[0, :2], b[1, :2]))
    return boxes


def perturb_distractors(env, seed: int) -> dict:
    """Place the distractor set on free table area (seeded); they stay dynamic, so arms may push them."""
    import torch
    from mani_skill.utils.structs.pose import Pose

    u = env.unwrapped
    items = _per_scene(u, "_gaudp_eval_distractors", lambda: _build_distractors(u))
    rng = _rng(seed, 2)
    boxes = _footprints(u)
    bases = [np.asarray(a.p[:2], np.float64) for a in u.SPEC.arms]
    placed: list[tuple[np.ndarray, float]] = []
    poses = []
    for actor, radius, height in items:
        for _ in range(200):
            xy = np.array([rng.uniform(*DISTRACTOR_REGION[0]), rng.uniform(*DISTRACTOR_REGION[1])])
            r = radius + DISTRACTOR_MARGIN
            if any(np.all(xy > lo - r) and np.all(xy < hi + r) for lo, hi in boxes):
                continue
            if any(np.linalg.norm(xy - b) < BASE_CLEARANCE for b in bases):
                continue
            if any(np.linalg.norm(xy - p) < r + pr for p, pr in placed):
                continue
            break
        else:
            continue  # no free spot for this one: leave it parked under the table
        placed.append((xy, radius))
        yaw = rng.uniform(0, 2 * np.pi)
        p = torch.tensor([[xy[0], xy[1], height + 0.002]], dtype=torch.float32)
        q = torch.tensor([[np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]], dtype=torch.float32)
        actor.set_pose(Pose.create_from_pq(p=p, q=q))
        actor.set_linear_velocity(torch.zeros(1, 3))
        actor.set_angular_velocity(torch.zeros(1, 3))
        poses.append([float(xy[0]), float(xy[1])])
    return {"distractors_xy": poses}


def _row(x, n: int) -> np.ndarray:
    x = x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)
    return np.asarray(x, np.float64).reshape(-1, n)[0]


def perturb_cameras(env, seed: int) -> dict:
    """Rotate (<= JITTER_DEG about a random axis) and shift (<= JITTER_M per axis) each agent camera."""
    import sapien

    u = env.unwrapped
    names = [c for c in u.SPEC.camera_names if "global" not in c]

    def originals() -> dict:
        out = {}
        for n in names:
            lp = u.scene.sensors[n].camera.get_local_pose()
            out[n] = (_row(lp.p, 3), _row(lp.q, 4))
        return out

    orig = _per_scene(u, "_gaudp_eval_cam_poses", originals)
    rng = _rng(seed, 3)
    out = {}
    for n in names:
        p, q = orig[n]
        dq = _random_rotation(rng, JITTER_DEG)
        dp = rng.uniform(-JITTER_M, JITTER_M, 3)
        q2 = _qmul(dq, q)
        u.scene.sensors[n].camera.set_local_pose(sapien.Pose(p=p + dp, q=q2 / np.linalg.norm(q2)))
        out[n] = {"dp": dp.tolist(), "dq": dq.tolist()}
    # gaudp.sim caches static camera poses per scene build: drop it so K/poses are read again.
    u._gaudp_camera_cache = None
    return {"camera_jitter": out}


_FUNCS: dict[str, Callable[[object, int], dict]] = {
    "lighting": perturb_lighting,
    "distractors": perturb_distractors,
    "camera-jitter": perturb_cameras,
}


def make_perturbation(names: Sequence[str]) -> Callable[[object, int], dict] | None:
    """One callable applying the named perturbations in order (None for none); rollout() calls it after reset."""
    names = check_perturbations(names)
    if not names:
        return None

    def apply(env, seed: int) -> dict:
        info = {}
        for n in names:
            info[n] = _FUNCS[n](env, seed)
        return info

    return apply
