"""The values each of the library's string options takes, with what each means, in a module that imports
nothing: the modules that act on an option take its values from here, and the CLI lists them in `--help`
from here without loading torch or the simulator."""

from __future__ import annotations

RENDER_PROFILES = {  # gaudp.sim.profiles.PROFILES, one RenderProfile each
    "fast": "128x96, minimal shader, low-poly Pandas",
    "paper": "320x240, default shader, RoboFactory's Pandas",
}
SIM_BACKENDS = ("cpu", "gpu", "auto")
PERTURBATIONS = ("lighting", "distractors", "camera-jitter")  # gaudp.evaluate.robustness
EVAL_SOURCES = {  # who acts in an evaluation's episodes
    "policy": "the policy of --ckpt",
    "expert": "the task's scripted expert",
    "hold": "nothing: the arms hold still",
}
RECORD_MODES = ("failures", "all", "none")  # which episodes an evaluation records
EXPORT_DTYPES = {  # gaudp.export.DTYPES: how an export stores its large tensors
    "float16": "half precision",
    "float32": "as trained",
    "int8": "each weight row as int8 with one float32 scale",
}
OTHER_VIEW_MODES = {  # how the reconstructor places views other than view 0
    "pose_depth": "depth + a predicted pose per view",
    "xyz": "NoPoSplat's point map in view 0's frame (unify_coords only: per-agent frames need the pose)",
}
SCALE_CAPS = ("soft", "clamp")  # how max_scale bounds the Gaussians' scales
TRUNK_DTYPE_CHOICES = {  # the reconstructor's transformer blocks at inference (--recon-dtype)
    "auto": "bfloat16 where the hardware has native bfloat16 matmuls, else float32",
    "float32": "float32",
    "bfloat16": "bfloat16",
}


def listed(values) -> str:
    """'a | b | c' for a CLI help: a dict's keys, with each one's meaning in brackets."""
    if isinstance(values, dict):
        return " | ".join(f"{k} ({v})" if v != k else k for k, v in values.items())
    return " | ".join(values)
