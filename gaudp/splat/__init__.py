"""Differentiable 3D Gaussian rasterization: RGB, expected depth and alpha (`rasterize`).

Backends: "numba" (CPU, the default there: one compiled front-to-back loop over depth-sorted Gaussians and
its reverse for the backward, ~2.9x the torch backend), "torch" (pure PyTorch, any device; per-pixel pair
lists from one packed-key sort, hand-written compositing backward), "dense" (every Gaussian against every pixel; the reference and benchmark baseline) and
"gsplat" (CUDA, optional extra). Math as 3DGS / gsplat >= 1.6: EWA projection with the clamped perspective
Jacobian, 0.3 px dilation, near/far culling, 3-sigma support, alpha clamp 0.99, 1/255 skip, early stop at
T <= 1e-4, depth = camera-z expected depth normalised by alpha.

The torch backend's elementwise kernels can be torch.compile'd (`set_compile(True)` or GAUDP_SPLAT_COMPILE=1;
off by default: a one-off ~1 min compile that pays off only for long jobs such as reconstructor training).
"""

from gaudp.splat.api import BACKENDS, RenderOutput, rasterize
from gaudp.splat.fuse import compile_enabled, set_compile
from gaudp.splat.project import ALPHA_MIN, EPS2D, MAX_ALPHA, SIGMA_CUT, T_MIN, Projected, project

__all__ = [
    "ALPHA_MIN",
    "BACKENDS",
    "EPS2D",
    "MAX_ALPHA",
    "SIGMA_CUT",
    "T_MIN",
    "Projected",
    "RenderOutput",
    "compile_enabled",
    "project",
    "rasterize",
    "set_compile",
]
