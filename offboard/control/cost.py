"""The cost of eq. 29 along M predicted paths, accumulated one horizon step at a time.

J = lambda * sum_{i=0}^{N_P} d(x_i) + (1 - lambda) * |r - x_N|, with d of eq. 28 (the
``Reference``) and r the target. The sum starts at i = 0 (docs/paper.md). Both PF-MPC planners
accumulate it in the same floating-point order: lambda * d_0, then + lambda * d_j per step, then
the terminal term; changing that order would change the commands.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from offboard.control.reference import Reference


class PathCost:
    """Eq. 29 for M paths. ``value`` (M,) is the cost so far; ``finish`` adds the terminal term.

    States are given as rows (at least 3, M): [north, east, down, ...] m, component-major.
    """

    def __init__(
        self, reference: Reference, lam: float, start_rows: np.ndarray, backend: str = "numpy"
    ) -> None:
        self.reference = reference
        self.lam = lam
        self._distance = (
            _kernel_distance(reference) if backend == "numba" else reference.distance_rows
        )
        self.value = lam * self._distance(start_rows)
        self._finished = False

    def add_step(self, rows: np.ndarray) -> np.ndarray:
        """Add lambda * d of one horizon step's states; returns d (M,) m (eq. 28)."""
        d = self._distance(rows)
        self.value += self.lam * d
        return d

    def select(self, idx: np.ndarray) -> None:
        """Follow a resampling: path m continues the cost of path idx[m]."""
        self.value = self.value[idx]

    def finish(self, final_rows: np.ndarray) -> np.ndarray:
        """Add (1 - lambda) * |r - x_N| for the final states; returns the cost J (M,)."""
        if self._finished:
            raise RuntimeError("PathCost.finish called twice")
        self._finished = True
        err = self.reference.target_ned_m[:, None] - final_rows[:3]
        self.value += (1.0 - self.lam) * np.sqrt(np.einsum("ij,ij->j", err, err))
        return self.value


def _kernel_distance(reference: Reference) -> Callable[[np.ndarray], np.ndarray]:
    """reference.distance_rows computed by the compiled kernel (within rounding)."""
    from offboard.model import kernel

    packed = kernel.pack_reference(
        reference.start_ned_m, reference.target_ned_m, reference.ts_m, reference.direction
    )

    def distance(rows: np.ndarray) -> np.ndarray:
        rows = np.ascontiguousarray(rows, dtype=float)
        out = np.empty(rows.shape[1])
        kernel.distance_into(rows, packed, out, np.empty(rows.shape[1]))
        return out

    return distance
