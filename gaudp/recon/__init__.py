"""NoPoSplat-style pose-free feed-forward reconstructor (paper section 3.2): model, scenes, training, metrics.

Typical use by the policy: `model = load_checkpoint(path, device).model; g = reconstruct(model, rgb, K)`
with rgb (B, V, 3, H, W) in [0, 1] at the model's size (model.cfg.image_height/width), K (B, V, 3, 3)
pixel intrinsics at that size; g is pixel-aligned (B, V, H, W) in view 0's camera frame.
"""

from gaudp.recon.checkpoint import load_checkpoint, save_checkpoint
from gaudp.recon.config import ReconConfig
from gaudp.recon.model import ReconModel, reconstruct

__all__ = ["ReconConfig", "ReconModel", "load_checkpoint", "reconstruct", "save_checkpoint"]
