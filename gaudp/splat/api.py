"""`rasterize()`: the one entry point; checks input, then dispatches to the numba, torch, dense or gsplat backend."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from gaudp.errors import BadInputError
from gaudp.splat import gsplat_backend, jit
from gaudp.splat.composite import composite, composite_autograd
from gaudp.splat.dense import composite_dense
from gaudp.splat.pairs import build_pairs
from gaudp.splat.project import project
from gaudp.types import Camera, Gaussians

Tensor = torch.Tensor
BACKENDS = ("auto", "numba", "torch", "dense", "gsplat")
DEPTH_EPS = 1e-10  # expected depth = D / max(alpha, eps), as gsplat's "ED"


@dataclass
class RenderOutput:
    """rgb (B, V, H, W, 3) with the background composited; depth (B, V, H, W) expected camera-z depth,
    normalised by alpha (sum_i w_i z_i / max(alpha, 1e-10); 0 where nothing was hit: mask a depth loss
    with alpha, its gradient grows like 1/alpha); alpha (B, V, H, W) accumulated opacity 1 - T_final."""

    rgb: Tensor
    depth: Tensor
    alpha: Tensor
    info: dict = field(default_factory=dict)


def _tensor(x, name: str, like: Tensor) -> Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not isinstance(x, torch.Tensor):
        raise BadInputError(f"rasterize: {name} must be a tensor or array, got {type(x).__name__}")
    return x.to(device=like.device, dtype=like.dtype)


def _check_finite(t: Tensor, name: str) -> None:
    if not bool(torch.isfinite(t).all()):
        raise BadInputError(f"rasterize: {name} has non-finite values (shape {tuple(t.shape)})")


def _prepare(gaussians: Gaussians, cameras: Camera, width, height, near, far, background):
    if not isinstance(gaussians, Gaussians):
        raise BadInputError(f"rasterize: gaussians must be a Gaussians, got {type(gaussians).__name__}")
    if not isinstance(cameras, Camera):
        raise BadInputError(f"rasterize: cameras must be a Camera, got {type(cameras).__name__}")
    for name, val in (("width", width), ("height", height)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val <= 0:
            raise BadInputError(f"rasterize: {name} must be a positive int, got {val!r}")
    if not (np.isfinite(near) and np.isfinite(far) and 0 < near < far):
        raise BadInputError(f"rasterize: need 0 < near < far (finite), got near={near}, far={far}")
    g = gaussians
    if not g.means.is_floating_point():
        raise BadInputError(f"rasterize: gaussians.means must be floating point, got {g.means.dtype}")
    lead = g.batch_shape
    if len(lead) == 0:
        raise BadInputError("rasterize: gaussians need leading dims (N,), (B, N) or (B, V, H, W); got none")
    if len(lead) == 1:
        g = g.map(lambda t, _n: t[None])
    elif len(lead) > 2:
        g = g.flatten(1)
    B, N = g.batch_shape
    ref = g.means
    for name in Gaussians._TENSORS:
        _check_finite(getattr(g, name), f"gaussians.{name}")
    op = g.opacities.detach()
    if N and (float(op.min()) < 0 or float(op.max()) > 1):
        raise BadInputError(
            f"rasterize: gaussians.opacities must lie in [0, 1], got range "
            f"[{float(op.min()):.3g}, {float(op.max()):.3g}]"
        )
    K = _tensor(cameras.K, "cameras.K", ref)
    wfc = _tensor(cameras.world_from_cam, "cameras.world_from_cam", ref)
    if K.dim() == 2:
        K = K[None]
    if wfc.dim() == 2:
        wfc = wfc[None]
    if K.dim() not in (3, 4) or K.shape[-2:] != (3, 3):
        raise BadInputError(f"rasterize: cameras.K must be (V, 3, 3) or (B, V, 3, 3), got {tuple(K.shape)}")
    if wfc.dim() not in (3, 4) or wfc.shape[-2:] != (4, 4):
        raise BadInputError(
            f"rasterize: cameras.world_from_cam must be (V, 4, 4) or (B, V, 4, 4), got {tuple(wfc.shape)}"
        )
    if K.shape[-3] == 0:
        raise BadInputError("rasterize: cameras hold zero views")
    if K.shape[:-2] != wfc.shape[:-2] and K.shape[-3] != wfc.shape[-3]:
        raise BadInputError(
            f"rasterize: cameras.K {tuple(K.shape)} and world_from_cam {tuple(wfc.shape)} "
            "disagree on the number of views"
        )
    V = K.shape[-3]
    for name, t in (("cameras.K", K), ("cameras.world_from_cam", wfc)):
        if t.dim() == 4 and t.shape[0] not in (1, B):
            raise BadInputError(f"rasterize: {name} has batch {t.shape[0]} but gaussians have batch {B}")
        _check_finite(t, name)
    K = K.expand(B, V, 3, 3) if K.dim() == 4 else K[None].expand(B, V, 3, 3)
    wfc = wfc.expand(B, V, 4, 4) if wfc.dim() == 4 else wfc[None].expand(B, V, 4, 4)
    if bool((K[..., 0, 0] <= 0).any() or (K[..., 1, 1] <= 0).any()):
        raise BadInputError("rasterize: cameras.K needs positive focal lengths fx, fy")
    bg = None
    if background is not None:
        bg = _tensor(background, "background", ref)
        if bg.shape[-1:] != (3,) or bg.dim() > 3:
            raise BadInputError(
                f"rasterize: background must be (3,), (V, 3) or (B, V, 3), got {tuple(bg.shape)}"
            )
        _check_finite(bg, "background")
        try:
            bg = bg.expand(B, V, 3)
        except RuntimeError:
            raise BadInputError(
                f"rasterize: background {tuple(bg.shape)} does not broadcast to {(B, V, 3)}"
            ) from None
    # General inverse (not R^T): predicted poses need not be exactly orthonormal; V small 4x4s are cheap.
    cfw = torch.linalg.inv(wfc)
    return g, K, cfw, bg, B, V


def _resolve_backend(backend: str, device: torch.device) -> str:
    if backend not in BACKENDS:
        raise BadInputError(f"rasterize: backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "auto":
        if device.type == "cuda":
            return "gsplat" if gsplat_backend.available() else "torch"
        return "numba" if device.type == "cpu" and jit.available() else "torch"
    if backend == "numba":
        if device.type != "cpu":
            raise BadInputError(f"rasterize: backend 'numba' runs on CPU tensors, got device {device}")
        if not jit.available():
            raise BadInputError(
                f"rasterize: backend 'numba' requested but numba does not import ({jit.unavailable_reason()})"
            )
    if backend == "gsplat":
        if device.type != "cuda":
            raise BadInputError(f"rasterize: backend 'gsplat' needs CUDA tensors, got device {device}")
        if not gsplat_backend.available():
            raise BadInputError(
                "rasterize: backend 'gsplat' requested but `import gsplat` fails "
                "(pip install 'gaudp-workbench[cuda]')"
            )
    return backend


def rasterize(
    gaussians: Gaussians,
    cameras: Camera,
    width: int,
    height: int,
    near: float = 0.01,
    far: float = 100.0,
    background=None,
    backend: str = "auto",
    *,
    autograd_composite: bool = False,
) -> RenderOutput:
    """Render Gaussians (N,), (B, N) or pixel-aligned (B, V', H', W') into (B, V) cameras.

    cameras: a Camera with K (V, 3, 3) or (B, V, 3, 3) pixel intrinsics and world_from_cam (V, 4, 4) or
    (B, V, 4, 4) in the Gaussians' frame (OpenCV). background: (3,), (V, 3) or (B, V, 3); default black.
    backend "auto" = "numba" (compiled loop) on CPU, gsplat on CUDA when installed, else "torch" (pure
    PyTorch, any device); "dense" is the all-pairs reference.
    Differentiable with respect to every Gaussian tensor. `autograd_composite` swaps the hand-written
    compositing backward for plain autograd (benchmarking / cross-checks only).
    """
    g, K, cfw, bg, B, V = _prepare(gaussians, cameras, width, height, near, far, background)
    which = _resolve_backend(backend, g.means.device)
    if autograd_composite and which == "numba":
        which = "torch"  # the autograd compositing is the torch backend's pair path
    info: dict = {"backend": which}
    if which == "gsplat":
        C, depth, A = gsplat_backend.rasterize_gsplat(
            g.means, g.quats, g.scales, g.opacities, g.colors, K, cfw, width, height, near, far
        )
    else:
        proj = project(g.means, g.quats, g.scales, g.opacities, g.colors, K, cfw, width, height, near, far)
        if which == "dense":
            out = composite_dense(proj, width, height)
        else:
            out = _composite_sorted(proj, width, height, info, autograd_composite, which == "numba")
        out = out.reshape(B, V, height, width, 5)
        C, D, A = out[..., :3], out[..., 3], out[..., 4]
        depth = D / A.clamp_min(DEPTH_EPS)
    rgb = C if bg is None else C + (1 - A)[..., None] * bg[:, :, None, None, :]
    return RenderOutput(rgb=rgb, depth=depth, alpha=A, info=info)


def _composite_sorted(
    proj, width: int, height: int, info: dict, autograd_composite: bool, use_jit: bool
) -> Tensor:
    """Depth-sort the visible (image, Gaussian) entries, then composite them (torch pairs or numba loop)."""
    n_img, N = proj.depths.shape
    dev = proj.depths.device
    key = torch.where(proj.valid, proj.depths.detach(), torch.full_like(proj.depths, float("inf")))
    order = torch.sort(key, dim=1, stable=True).indices  # (I, N) front to back per image
    vs = proj.valid.gather(1, order)
    flat = (order + torch.arange(n_img, device=dev)[:, None] * N)[vs]  # (G,) in (image, depth) order
    params = torch.cat(
        [proj.means2d, proj.conics, proj.opacities[..., None], proj.colors, proj.depths[..., None]], -1
    ).reshape(n_img * N, 10)[flat]
    boxes = proj.boxes.reshape(n_img * N, 4)[flat]
    image = torch.div(flat, N, rounding_mode="floor")
    info["num_gaussians_visible"] = int(flat.numel())
    if use_jit:
        return jit.composite_jit(params, boxes, image, width, height, n_img, info)
    det = params.detach()
    pairs = build_pairs(det[:, 0:2], det[:, 2:5], det[:, 5], boxes, image, width, height, n_img)
    info["num_pairs"] = int(pairs.pix.numel())
    return composite_autograd(params, pairs) if autograd_composite else composite(params, pairs)
