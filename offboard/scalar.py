"""numpy's elementwise results on Python floats, for the 3-vectors of the control step.

A numpy call on a (3,) array costs about a microsecond of dispatch; the controller, the PID
baseline and the disturbance observer make dozens per step. These give numpy's numbers bit for
bit (the same IEEE operations in the same order; tests/test_core_controller_floats.py checks
them on special values), so replacing a numpy call by one of them changes no command.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def sign(x: float) -> float:
    """np.sign of one float: -1, 0 or 1 (NaN for NaN)."""
    return x if x != x else (1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0)


def clip(x: float, lo: float, hi: float) -> float:
    """np.clip of one float between float bounds, as numpy computes it (measured, numpy 2.4):
    NaN kept, x kept on a tie with a bound (-0.0 stays -0.0 against a bound of 0.0), else the
    bound it passed. (With array bounds numpy returns the bound on a tie.)"""
    if x != x:
        return x
    if x < lo:
        x = lo
    return hi if x > hi else x


def cross(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """np.cross of two 3-vectors, the same products and differences (each rounded once)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def all_finite(v: Any) -> bool:
    """np.all(np.isfinite(v)), on floats for a 1-D float64 array (the controller's vectors)."""
    if type(v) is np.ndarray and v.ndim == 1 and v.dtype == np.float64:
        return all(map(math.isfinite, v.tolist()))
    return bool(np.all(np.isfinite(v)))
