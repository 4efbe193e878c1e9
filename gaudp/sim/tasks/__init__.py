"""The six RoboFactory tasks, one per file. TASK_MODULES is the one list of tasks (in the paper's table
order); importing this package registers them with ManiSkill. A new task is a file here plus its entry
below, and an expert solution file of the same name in gaudp/experts/solutions/."""

from gaudp.sim.tasks import (
    camera_alignment,
    lift_barrier,
    place_food,
    take_photo,
    three_robots_stack_cube,
    two_robots_stack_cube,
)

TASK_MODULES = (
    lift_barrier,
    place_food,
    two_robots_stack_cube,
    camera_alignment,
    three_robots_stack_cube,
    take_photo,
)
