"""The switch between the compiled per-step work (``_kernels``, numba) and the numpy reference.

``kernels()`` returns the compiled kernels (a ``Kernels`` handle), or ``None`` for the numpy
path: numba not installed, ``RSCA_GYM_FAST=0`` in the environment, or inside ``with
reference():``. Objects fix their path when they are built (a filter, its between-samples checks,
a ``SafetyWrapper`` and the filters it builds at resets), so one process can run both paths side
by side (``tests/test_fast_path.py``, ``benchmarks/``). numba is imported on the first call, not
with ``rsca_gym``: the first shield pays for it (about 0.8 s per process here), and once per
machine for compiling the kernels (about 4 s; cached on disk after that).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from types import ModuleType

__all__ = ["Kernels", "enabled", "kernels", "reference"]

_forced_off = 0  # depth of `with reference():`
_loaded: Kernels | None = None
_failed = False


class Kernels:
    """The compiled kernels as attributes (``_kernels.__all__``). A copy or a pickle of an object
    holding one looks them up again where it is loaded (``kernels()``: ``None`` there if numba is
    missing or the path is switched off), so shields still copy and cross processes."""

    bind_bounds: Callable[..., tuple]
    step_ok: Callable[..., bool]
    plan_ok: Callable[..., bool]
    envelope_frames: Callable[..., tuple]
    failsafe_frames: Callable[..., tuple]

    def __init__(self, module: ModuleType) -> None:
        for name in module.__all__:
            setattr(self, name, getattr(module, name))

    def __reduce__(self):
        return (kernels, ())


def enabled() -> bool:
    """Whether objects built now use the compiled checks."""
    return kernels() is not None


def kernels() -> Kernels | None:
    """The compiled kernels, or ``None`` where the numpy reference is to be used."""
    global _loaded, _failed
    if _forced_off or _failed or os.environ.get("RSCA_GYM_FAST", "1") == "0":
        return None
    if _loaded is None:
        try:
            from . import _kernels
        except ImportError:  # numba missing (or unusable on this platform): the reference path
            _failed = True
            return None
        _loaded = Kernels(_kernels)
    return _loaded


@contextlib.contextmanager
def reference() -> Iterator[None]:
    """Objects built inside use the numpy reference path."""
    global _forced_off
    _forced_off += 1
    try:
        yield
    finally:
        _forced_off -= 1
