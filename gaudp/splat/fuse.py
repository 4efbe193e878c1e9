"""Optional torch.compile of the rasterizer's elementwise kernels, with a safe eager fallback.

Why: on CPU the eager backend is bound by memory traffic, each of ~100 elementwise ops and gathers over the
~2.7M (pixel, Gaussian) pairs writes a fresh tensor. Inductor fuses a chain (gathers included, as indirect
loads) into one C++ loop: measured ~3.7x on the backward's elementwise part. It costs a one-off compile
(~40 s per process on the loaded 2-core machine; the inductor disk cache makes later processes faster), so
it is off by default and meant for long jobs (reconstructor training): `set_compile(True)` or the
environment variable GAUDP_SPLAT_COMPILE=1. Shapes are compiled dynamic, so a new pair count does not
recompile. Any compile or run failure switches that kernel back to eager for the rest of the process.

Kernels run only inside no-grad code (the compositing Function's forward and backward): compiling the
autograd-tracked projection was tried and gave wrong gradients on a second backward with retain_graph=True
(torch 2.14 AOTAutograd with donated buffers off), so projection stays eager.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable

import torch

_enabled: bool | None = None  # None: read GAUDP_SPLAT_COMPILE on first use
_compiled: dict[str, Callable] = {}
_broken: set[str] = set()


def set_compile(enabled: bool) -> None:
    """Turn compiled kernels on or off for this process (off by default)."""
    global _enabled
    _enabled = bool(enabled)


def compile_enabled() -> bool:
    global _enabled
    if _enabled is None:
        _enabled = os.environ.get("GAUDP_SPLAT_COMPILE", "0").lower() in ("1", "true", "yes")
    return _enabled


def kernel(fn: Callable) -> Callable:
    """Decorate a pure tensor function: eager unless compiling is enabled, then torch.compile(dynamic)."""
    name = fn.__qualname__

    def call(*args):
        if not compile_enabled() or name in _broken or torch.compiler.is_compiling():
            return fn(*args)
        cfn = _compiled.get(name)
        if cfn is None:
            cfn = _compiled[name] = torch.compile(fn, dynamic=True)
        try:
            return cfn(*args)
        except Exception as exc:  # noqa: BLE001 - any inductor failure: stay correct, run eager
            _broken.add(name)
            warnings.warn(
                f"gaudp.splat: compiled kernel {name} failed ({type(exc).__name__}: {exc}); using eager",
                RuntimeWarning,
                stacklevel=2,
            )
            return fn(*args)

    call.eager = fn
    call.__doc__ = fn.__doc__
    call.__name__ = fn.__name__
    return call
