"""The stub's world noise: process noise and wind for the plant, measurement noise for telemetry.

Each draws only from the ``numpy.random.Generator`` it is given (seeded from ``--seed``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sitl_stub.physics import Disturbance


class Environment:
    """Process noise xi (eq. 15) and wind, redrawn every ``dt_s`` and held in between.

    process_var (6,): variances of [a_n, a_e, a_d] (m/s^2)^2 and [alpha_x, alpha_y, alpha_z]
    (rad/s^2)^2 per dt_s step (the paper's Sigma_v, as offboard.config.NoiseParams).
    wind_ned_m_s (3,): steady wind. gust_m_s: standard deviation of a first-order Gauss-Markov
    gust on each axis (vertical at half of it), correlation time gust_time_s.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        process_var: Sequence[float],
        dt_s: float,
        wind_ned_m_s: Sequence[float] = (0.0, 0.0, 0.0),
        gust_m_s: float = 0.0,
        gust_time_s: float = 2.0,
    ) -> None:
        self.rng = rng
        self.std = np.sqrt(np.asarray(process_var, dtype=float))
        self.dt_s = dt_s
        self.wind = np.asarray(wind_ned_m_s, dtype=float)
        self.gust_std = gust_m_s * np.array([1.0, 1.0, 0.5])
        self.gust_a = math.exp(-dt_s / gust_time_s)
        self.gust = np.zeros(3)
        self.current = Disturbance(self.wind.copy(), np.zeros(3), np.zeros(3))

    def advance(self) -> Disturbance:
        """Draw the disturbance for the next dt_s."""
        xi = self.rng.standard_normal(6) * self.std
        if self.gust_std.any():
            n = self.rng.standard_normal(3)
            spread = math.sqrt(1.0 - self.gust_a**2) * self.gust_std
            self.gust = self.gust_a * self.gust + spread * n
        self.current = Disturbance(self.wind + self.gust, xi[:3], xi[3:])
        return self.current


class Sensors:
    """Measurement noise eta (Sigma_w) on the reported position (m) and attitude (rad)."""

    def __init__(self, rng: np.random.Generator, measurement_var: Sequence[float]) -> None:
        self.rng = rng
        self.std = np.sqrt(np.asarray(measurement_var, dtype=float))

    def position(self, pos_ned_m: np.ndarray) -> np.ndarray:
        """Noisy position (3,) m NED."""
        return pos_ned_m + self.rng.standard_normal(3) * self.std[:3]

    def attitude(self, euler_rad: np.ndarray) -> np.ndarray:
        """Noisy roll, pitch, yaw (3,) rad; yaw wrapped to [-pi, pi)."""
        e = euler_rad + self.rng.standard_normal(3) * self.std[3:]
        e[2] = (e[2] + math.pi) % (2.0 * math.pi) - math.pi
        return e
