"""The six RoboFactory tasks, one per file; importing this package registers them with ManiSkill."""

from gaudp.sim.tasks import (  # noqa: F401
    camera_alignment,
    lift_barrier,
    place_food,
    take_photo,
    three_robots_stack_cube,
    two_robots_stack_cube,
)
