"""Disturbances of a simulated world: steady wind plus a Gauss-Markov gust.

The one wind model of the headless world (``offboard.simulate``) and the stub vehicle
(``sitl_stub.sensors``). All vectors are NED, m/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np


class NormalSource(Protocol):
    """What Wind draws from: a numpy Generator, or ``offboard.sim.draws.TruthDraws``."""

    def standard_normal(self, size: int) -> np.ndarray: ...


class Wind:
    """Steady wind plus a first-order Gauss-Markov (Ornstein-Uhlenbeck) gust, sampled every dt_s.

    steady_ned_m_s (3,): steady wind, m/s NED. gust_std_m_s (3,): stationary standard deviation
    of the gust per axis, m/s. time_constant_s: gust correlation time, s. dt_s: sample step, s.

    Draws only from rng, always 3 standard normals at creation (the first gust, from the
    stationary law) and 3 per ``advance``, whatever the standard deviation (0 included), so the
    numbers drawn after it do not depend on the gust settings:
    ``gust' = gust * decay + drive * n`` with ``decay = exp(-dt / tau)``,
    ``drive = gust_std * sqrt(1 - decay**2)``.
    """

    def __init__(
        self,
        steady_ned_m_s: Sequence[float] | np.ndarray,
        gust_std_m_s: Sequence[float] | np.ndarray,
        time_constant_s: float,
        dt_s: float,
        rng: NormalSource,
        exp: Callable[[float], float] = math.exp,
    ) -> None:
        self.steady = np.asarray(steady_ned_m_s, dtype=float)
        self.gust_std = np.asarray(gust_std_m_s, dtype=float)
        self.decay = exp(-dt_s / time_constant_s)
        self.drive = self.gust_std * math.sqrt(1.0 - self.decay**2)
        self.rng = rng
        self.gust = rng.standard_normal(3) * self.gust_std

    @property
    def current(self) -> np.ndarray:
        """The wind now (3,), m/s NED: steady + gust (a new array)."""
        return self.steady + self.gust

    def advance(self) -> np.ndarray:
        """Step the gust by dt_s -> the new ``current`` (3,), m/s NED."""
        self.gust = self.gust * self.decay + self.drive * self.rng.standard_normal(3)
        return self.current
