"""numba's ``njit`` (with its on-disk cache) where numba imports, the plain Python function where it does not.

The compiled kernels of the collision checker, the compiled arm kinematics and the fluid solver are written as
plain Python over arrays; their callers keep a NumPy reference path, so a machine without numba runs correctly,
only slower. ``AVAILABLE`` says which of the two :func:`njit` gives.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

try:
    import numba
except ImportError:  # the callers' NumPy paths are the reference; numba only makes them faster
    numba = None  # type: ignore[assignment]

#: Whether numba could be imported (compiled kernels are then what :func:`njit` returns).
AVAILABLE = numba is not None


def njit(fn: Callable[..., Any]) -> Any:
    """``fn`` compiled by ``numba.njit(cache=True)``, or ``fn`` itself without numba (typed ``Any``: mypy cannot
    see through numba's dispatchers, so each kernel's typed wrapper is its interface)."""
    return numba.njit(cache=True)(fn) if numba is not None else fn


__all__ = ["AVAILABLE", "njit"]
