"""The stub's world noise: process noise and wind for the plant, measurement noise for telemetry.

Each draws only from the ``numpy.random.Generator`` it is given (seeded from ``--seed``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from offboard.sim.disturbances import Wind
from sitl_stub.physics import Disturbance

GUST_AXIS_SCALE = (1.0, 1.0, 0.5)  # --gust G: std G north and east, G/2 down


class Environment:
    """Process noise xi (eq. 15) and wind, redrawn every ``dt_s`` and held in between.

    process_var (6,): variances of [a_n, a_e, a_d] (m/s^2)^2 and [alpha_x, alpha_y, alpha_z]
    (rad/s^2)^2 per dt_s step (the paper's Sigma_v, as offboard.config.NoiseParams).
    wind_ned_m_s (3,): steady wind, m/s. gust_m_s: standard deviation (m/s) of the headless
    world's Gauss-Markov gust (``offboard.sim.disturbances.Wind``) on each horizontal axis,
    half of it vertically; correlation time gust_time_s (s). Per step: xi, then the gust.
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
        gust_std = gust_m_s * np.array(GUST_AXIS_SCALE)
        self.wind = Wind(wind_ned_m_s, gust_std, gust_time_s, dt_s, rng)
        self.current = Disturbance(self.wind.current, np.zeros(3), np.zeros(3))

    def advance(self) -> Disturbance:
        """Draw the disturbance for the next dt_s (the wind steps on after it)."""
        xi = self.rng.standard_normal(6) * self.std
        self.current = Disturbance(self.wind.current, xi[:3], xi[3:])
        self.wind.advance()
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
