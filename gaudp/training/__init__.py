"""What every training loop (policy, reconstructor, head distillation) shares about running: the warm-up +
cosine LR schedule, the metrics log, step checkpoints with an atomic latest marker, the NaN/Inf stop, the
stop between steps on Ctrl-C / SIGTERM, and device resolution. The loops keep what differs
(model, loss, checkpoint contents). Each loop's on-disk layout and saved field spellings are read as they
are, so any run dir on disk resumes.
"""

from gaudp.training.checkpoints import (
    POLICY_STEPS,
    RECON_STEPS,
    StepCheckpoints,
    StepLayout,
    read_marker,
    write_marker,
)
from gaudp.training.device import resolve_device
from gaudp.training.divergence import TrainingDivergedError, check_finite_loss
from gaudp.training.interrupt import StopBetweenSteps, TrainingInterrupted
from gaudp.training.metrics import MetricsLog
from gaudp.training.schedule import warmup_cosine

__all__ = [
    "POLICY_STEPS",
    "RECON_STEPS",
    "MetricsLog",
    "StepCheckpoints",
    "StepLayout",
    "StopBetweenSteps",
    "TrainingDivergedError",
    "TrainingInterrupted",
    "check_finite_loss",
    "read_marker",
    "resolve_device",
    "warmup_cosine",
    "write_marker",
]
