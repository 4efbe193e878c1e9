"""Primitive assets standing in for RoboFactory's meshes (barrier, pot + lid, meat, camera), with the same grasp
geometry. Each builder returns one actor whose origin and local axes are
documented, so grasp and target frames can be written in the object's local frame.

Colliders are boxes and cylinders only (convex, cheap, stable on the CPU and GPU backends). SAPIEN cylinders run
along local x; `_Z_UP` turns one upright.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import sapien.physx as physx
from mani_skill.utils.building import actors

_Z_UP = [0.7071068, 0.0, 0.7071068, 0.0]  # cylinder axis x -> z

WOOD = [0.62, 0.45, 0.28, 1.0]
GREY = [0.55, 0.55, 0.58, 1.0]
STEEL = [0.75, 0.76, 0.80, 1.0]
YELLOW = [0.95, 0.75, 0.10, 1.0]
MEAT = [0.78, 0.28, 0.25, 1.0]
DARK = [0.12, 0.12, 0.14, 1.0]
POT = [0.35, 0.37, 0.42, 1.0]
BLUE = [12 / 255, 42 / 255, 160 / 255, 1.0]
GREEN = [0.0, 1.0, 0.0, 1.0]
RED = [1.0, 0.0, 0.0, 1.0]


@dataclass(frozen=True)
class Part:
    """One primitive of a compound actor, in the actor's local frame."""

    kind: str  # "box" (size = half extents xyz) | "cyl" (size = (radius, half_height), upright)
    size: tuple[float, ...]
    p: tuple[float, float, float]
    color: tuple[float, ...] = tuple(GREY)
    collide: bool = True

    @property
    def volume(self) -> float:
        if self.kind == "box":
            return 8.0 * float(np.prod(self.size))
        r, hh = self.size
        return float(np.pi * r * r * 2 * hh)


def _material(static: float, dynamic: float) -> physx.PhysxMaterial:
    return physx.PhysxMaterial(static_friction=static, dynamic_friction=dynamic, restitution=0.0)


def build_compound(
    scene,
    name: str,
    parts: list[Part],
    *,
    body: str = "dynamic",
    mass: float | None = None,
    friction: tuple[float, float] = (0.3, 0.3),
    initial_p: tuple[float, float, float] = (0.0, 0.0, 0.0),
):
    """Build one actor from primitives. `mass` sets the density so the colliders weigh `mass` kg in total."""
    b = scene.create_actor_builder()
    solid = [p for p in parts if p.collide]
    density = 1000.0
    if mass is not None and solid:
        density = mass / sum(p.volume for p in solid)
    mat = _material(*friction)
    for part in parts:
        render_mat = sapien.render.RenderMaterial(base_color=list(part.color))
        if part.kind == "box":
            pose = sapien.Pose(p=list(part.p))
            b.add_box_visual(pose, half_size=list(part.size), material=render_mat)
            if part.collide:
                b.add_box_collision(pose, half_size=list(part.size), material=mat, density=density)
        elif part.kind == "cyl":
            pose = sapien.Pose(p=list(part.p), q=_Z_UP)
            r, hh = part.size
            b.add_cylinder_visual(pose, radius=r, half_length=hh, material=render_mat)
            if part.collide:
                b.add_cylinder_collision(pose, radius=r, half_length=hh, material=mat, density=density)
        else:
            raise ValueError(f"Part.kind must be 'box' or 'cyl', got {part.kind!r}")
    b.initial_pose = sapien.Pose(p=list(initial_p))
    if body == "dynamic":
        return b.build(name=name)
    if body == "kinematic":
        return b.build_kinematic(name=name)
    if body == "static":
        return b.build_static(name=name)
    raise ValueError(f"body must be dynamic|kinematic|static, got {body!r}")


# ------------------------------------------------------------------------------------------------
# Scene: table + ground
# ------------------------------------------------------------------------------------------------

TABLE_HALF = (1.51, 3.0225, 0.46)  # RoboFactory's table collider: 3.02 x 6.045 x 0.92 m
TABLE_CENTER = (-0.12, 0.0, -0.46)  # top at z = 0
GROUND_Z = -0.92


def build_table(scene):
    """Kinematic box, top at z = 0, plus a ground plane at z = -0.92 (RoboFactory's table scene, no mesh)."""
    table = build_compound(
        scene,
        "table",
        [Part("box", TABLE_HALF, (0, 0, 0), tuple(WOOD))],
        body="kinematic",
        initial_p=TABLE_CENTER,
    )
    g = scene.create_actor_builder()
    g.add_plane_collision(sapien.Pose(p=[0, 0, GROUND_Z], q=[0.7071068, 0, -0.7071068, 0]))
    g.add_box_visual(
        sapien.Pose(p=[0, 0, GROUND_Z - 0.005]),
        half_size=[20, 20, 0.005],
        material=sapien.render.RenderMaterial(base_color=[0.30, 0.30, 0.32, 1.0]),
    )
    g.initial_pose = sapien.Pose()
    ground = g.build_static(name="ground")
    return table, ground


# ------------------------------------------------------------------------------------------------
# Objects
# ------------------------------------------------------------------------------------------------

# Barrier: rail along local x at height RAIL_Z, two end posts; origin at floor level under the rail centre.
BARRIER_RAIL_HALF = (0.27, 0.015, 0.015)
BARRIER_RAIL_Z = 0.074
BARRIER_GRASP_X = 0.222  # grasp points at local (+-0.222, 0, 0.074)
BARRIER_POST_HALF = (0.01, 0.06, 0.0325)
BARRIER_POST_X = 0.255


def build_barrier(scene, name: str = "barrier", mass: float = 0.1):
    parts = [
        Part("box", BARRIER_RAIL_HALF, (0.0, 0.0, BARRIER_RAIL_Z), tuple(YELLOW)),
        Part("box", BARRIER_POST_HALF, (-BARRIER_POST_X, 0.0, BARRIER_POST_HALF[2]), tuple(DARK)),
        Part("box", BARRIER_POST_HALF, (BARRIER_POST_X, 0.0, BARRIER_POST_HALF[2]), tuple(DARK)),
    ]
    return build_compound(scene, name, parts, mass=mass, initial_p=(0.0, 0.0, 2.0))


# Pot: origin at the pot centre, POT_ORIGIN_Z above the table; floor + a ring of wall boxes (static, kinematic).
POT_ORIGIN_Z = 0.08
POT_RADIUS = 0.09
POT_HEIGHT = 0.13  # rim at world z = 0.13
POT_WALL = 0.01
POT_WALL_SEGMENTS = 16


def build_pot(scene, name: str = "pot"):
    """Floor disk plus POT_WALL_SEGMENTS yawed wall boxes in a ring; kinematic (RoboFactory fixes the pot root)."""
    b = scene.create_actor_builder()
    mat = _material(0.3, 0.3)
    rm = sapien.render.RenderMaterial(base_color=list(POT))
    bottom = -POT_ORIGIN_Z
    floor = sapien.Pose(p=[0.0, 0.0, bottom + POT_WALL / 2], q=_Z_UP)
    b.add_cylinder_visual(floor, radius=POT_RADIUS, half_length=POT_WALL / 2, material=rm)
    b.add_cylinder_collision(floor, radius=POT_RADIUS, half_length=POT_WALL / 2, material=mat)
    half_len = POT_RADIUS * np.tan(np.pi / POT_WALL_SEGMENTS) + 0.002
    r = POT_RADIUS - POT_WALL / 2
    hs = [POT_WALL / 2, half_len, POT_HEIGHT / 2]
    for k in range(POT_WALL_SEGMENTS):
        a = 2 * np.pi * k / POT_WALL_SEGMENTS
        pose = sapien.Pose(
            p=[r * np.cos(a), r * np.sin(a), bottom + POT_HEIGHT / 2],
            q=[np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)],
        )
        b.add_box_visual(pose, half_size=hs, material=rm)
        b.add_box_collision(pose, half_size=hs, material=mat)
    b.initial_pose = sapien.Pose(p=[0.0, 1.5, 1.0])
    return b.build_kinematic(name=name)


# Lid: disk resting on the rim, handle on top (long along local x). Origin at the lid's bottom centre.
LID_RADIUS = 0.095
LID_THICK = 0.01
LID_HANDLE_HALF = (0.03, 0.01, 0.015)
LID_HANDLE_Z = LID_THICK + LID_HANDLE_HALF[2]  # handle centre above the lid origin


def build_lid(scene, name: str = "lid", mass: float = 0.05):
    parts = [
        Part("cyl", (LID_RADIUS, LID_THICK / 2), (0.0, 0.0, LID_THICK / 2), tuple(STEEL)),
        Part("box", LID_HANDLE_HALF, (0.0, 0.0, LID_HANDLE_Z), tuple(DARK)),
    ]
    return build_compound(scene, name, parts, mass=mass, initial_p=(0.5, 1.5, 1.0))


# Meat: flat box, long along local x; origin at its centre.
MEAT_HALF = (0.05, 0.025, 0.015)


def build_meat(scene, name: str = "meat", mass: float = 0.5, friction: tuple[float, float] = (0.5, 0.3)):
    return build_compound(
        scene,
        name,
        [Part("box", MEAT_HALF, (0.0, 0.0, 0.0), tuple(MEAT))],
        mass=mass,
        friction=friction,
        initial_p=(1.0, 1.5, 1.0),
    )


# Photo camera: body long along local x (0.24 m), origin at the bottom centre. Lens on the local -y face; grip
# tabs protrude from both ends, centred at local x = +-0.145 (arm 0 holds the -x tab, arm 1 the +x tab; far
# out so the holding hands leave the shutter free and the arms reach the tabs from y = -+0.85); shutter button
# on top at local (-0.09, -0.035), which the 88-degree yaw maps to RoboFactory's world offset (+0.035, -0.09).
CAMERA_BODY_HALF = (0.12, 0.04, 0.045)
CAMERA_TAB_HALF = (0.025, 0.015, 0.025)
CAMERA_TAB_X = CAMERA_BODY_HALF[0] + CAMERA_TAB_HALF[0]
CAMERA_TAB_Y = 0.01
CAMERA_TAB_Z = 0.045
CAMERA_BUTTON = (-0.09, -0.035)
CAMERA_BUTTON_R = 0.01
CAMERA_BUTTON_HALF_H = 0.004


def build_photo_camera(scene, name: str = "camera", mass: float = 0.001):
    h = CAMERA_BODY_HALF
    parts = [
        Part("box", h, (0.0, 0.0, h[2]), tuple(DARK)),
        Part("box", CAMERA_TAB_HALF, (-CAMERA_TAB_X, CAMERA_TAB_Y, CAMERA_TAB_Z), tuple(GREY)),
        Part("box", CAMERA_TAB_HALF, (CAMERA_TAB_X, CAMERA_TAB_Y, CAMERA_TAB_Z), tuple(GREY)),
        Part(
            "cyl",
            (CAMERA_BUTTON_R, CAMERA_BUTTON_HALF_H),
            (*CAMERA_BUTTON, 2 * h[2] + CAMERA_BUTTON_HALF_H),
            tuple(RED),
        ),
    ]
    b = _compound_with_lens(scene, parts, mass)
    b.initial_pose = sapien.Pose(p=[1.5, 1.5, 1.0])
    return b.build(name=name)


def _compound_with_lens(scene, parts: list[Part], mass: float):
    """The camera's lens is a cylinder along local -y, which Part cannot express; add it by hand."""
    b = scene.create_actor_builder()
    lens_r, lens_half = 0.03, 0.02
    vol = sum(p.volume for p in parts) + np.pi * lens_r**2 * 2 * lens_half
    density = mass / vol
    mat = _material(0.3, 0.3)
    for part in parts:
        rm = sapien.render.RenderMaterial(base_color=list(part.color))
        if part.kind == "box":
            pose = sapien.Pose(p=list(part.p))
            b.add_box_visual(pose, half_size=list(part.size), material=rm)
            b.add_box_collision(pose, half_size=list(part.size), material=mat, density=density)
        else:
            pose = sapien.Pose(p=list(part.p), q=_Z_UP)
            b.add_cylinder_visual(pose, radius=part.size[0], half_length=part.size[1], material=rm)
            b.add_cylinder_collision(
                pose, radius=part.size[0], half_length=part.size[1], material=mat, density=density
            )
    lens_pose = sapien.Pose(
        p=[0.03, -(CAMERA_BODY_HALF[1] + lens_half), CAMERA_BODY_HALF[2]], q=[0.7071068, 0.0, 0.0, -0.7071068]
    )  # cylinder x -> -y
    b.add_cylinder_visual(
        lens_pose,
        radius=lens_r,
        half_length=lens_half,
        material=sapien.render.RenderMaterial(base_color=[0.05, 0.05, 0.05, 1.0]),
    )
    b.add_cylinder_collision(lens_pose, radius=lens_r, half_length=lens_half, material=mat, density=density)
    return b


PEDESTAL_HALF = 0.06


def build_pedestal(scene, name: str = "pedestal"):
    """Static grey cube, half of it sunk into the table (top at z = 0.09 when its centre is at z = 0.03)."""
    return build_compound(
        scene,
        name,
        [Part("box", (PEDESTAL_HALF,) * 3, (0.0, 0.0, 0.0), tuple(GREY))],
        body="kinematic",
        initial_p=(-1.0, 1.5, 1.0),
    )


CUBE_HALF = 0.02


def build_cube(scene, name: str, color, initial_p):
    return actors.build_cube(
        scene, half_size=CUBE_HALF, color=list(color), name=name, initial_pose=sapien.Pose(p=list(initial_p))
    )


def build_goal(scene, name: str, radius: float):
    """RoboFactory's red/white target: visual only, kinematic; its local x is the disk normal."""
    return actors.build_red_white_target(
        scene,
        radius=radius,
        thickness=5e-5,
        name=name,
        add_collision=False,
        body_type="kinematic",
        initial_pose=sapien.Pose(p=[0, 0, -5]),
    )
