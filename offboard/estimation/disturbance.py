"""Offset-free estimation of an unmodelled acceleration (wind drag, a wrong mass).

The filter predicts with the current estimate d (3,) m/s^2 NED added to the model's
acceleration; what the measurements then still pull the velocity by, v_post - v_prior, is
integrated into d. This is the disturbance-observer half of offset-free MPC: the planner's
rollouts carry d, so a steady push is compensated instead of leaving a steady-state error.
"""

from __future__ import annotations

import math

import numpy as np

from offboard import scalar


class DisturbanceObserver:
    """d <- clip(d + (v_post - v_prior) / time_constant_s, +-max_m_s2), per filter update."""

    def __init__(self, time_constant_s: float, max_m_s2: float) -> None:
        self.time_constant_s = time_constant_s
        self.max_m_s2 = max_m_s2
        self.accel_ned_m_s2 = np.zeros(3)

    def update(self, vel_prior_ned_m_s: np.ndarray, vel_post_ned_m_s: np.ndarray) -> None:
        """Fold in one update: weighted-mean velocity (3,) m/s before and after the weights."""
        tc = self.time_constant_s
        step = [
            (b - a) / tc
            for a, b in zip(vel_prior_ned_m_s.tolist(), vel_post_ned_m_s.tolist(), strict=True)
        ]
        if not all(map(math.isfinite, step)):
            return
        lim = self.max_m_s2
        d = self.accel_ned_m_s2
        for i, (now, s) in enumerate(zip(d.tolist(), step, strict=True)):
            d[i] = scalar.clip(now + s, -lim, lim)

    def reset(self) -> None:
        self.accel_ned_m_s2[:] = 0.0
