"""Curves whose knot types are known, for the knot oracle's and the suture's tests."""

from __future__ import annotations

import numpy as np


def trefoil(t: np.ndarray) -> np.ndarray:
    """The (2, 3) torus knot: its projection along z is the standard three-crossing diagram."""
    return np.stack([(2 + np.cos(3 * t)) * np.cos(2 * t), (2 + np.cos(3 * t)) * np.sin(2 * t), np.sin(3 * t)], axis=1)


def open_trefoil(scale: float, tail: float, n: int = 800) -> np.ndarray:
    """An overhand knot in a thread: the trefoil cut open at (3, 0, 0), both ends led away along +x, apart in y."""
    eps = 0.02
    core = trefoil(np.linspace(eps, 2 * np.pi - eps, n)) * scale
    head = np.linspace([3 * scale + tail, tail / 2, 0.0], core[0], 40, endpoint=False)
    end = np.linspace(core[-1], [3 * scale + tail, -tail / 2, 0.0], 40)[1:]
    return np.vstack([head, core, end])
