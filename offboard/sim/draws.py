"""The headless truth's random draws: a numpy Generator's, with the normals the same bits on
every CPU when the numba backend runs.

numpy's ``standard_normal`` is its ziggurat, whose rare wedge and tail draws call libm, and
glibc's libm differs between its FMA and SSE2 variants; on the numba backend the normals come
from ``offboard.model.pcg64_kernel`` on the same Generator (the same numbers but in those
rare paths). Uniforms are numpy's, exact on every CPU.
"""

from __future__ import annotations

import numpy as np


class TruthDraws:
    """``standard_normal(n)`` and ``random()`` on rng, in the order they are called."""

    def __init__(self, rng: np.random.Generator, backend: str) -> None:
        self.rng = rng
        self._stream = None
        if backend == "numba":
            from offboard.model.pcg64_kernel import Pcg64Stream

            self._stream = Pcg64Stream.for_generator(rng)

    def standard_normal(self, size: int) -> np.ndarray:
        """(size,) N(0, 1) draws."""
        if self._stream is not None:
            return self._stream.normals((size,))
        return self.rng.standard_normal(size)

    def random(self) -> float:
        """One uniform in [0, 1)."""
        return float(self.rng.random())
