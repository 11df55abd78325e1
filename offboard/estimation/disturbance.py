"""Offset-free estimation of an unmodelled acceleration (wind drag, a wrong mass).

The filter predicts with the current estimate d (3,) m/s^2 NED added to the model's
acceleration; what the measurements then still pull the velocity by, v_post - v_prior, is
integrated into d. This is the disturbance-observer half of offset-free MPC: the planner's
rollouts carry d, so a steady push is compensated instead of leaving a steady-state error.
"""

from __future__ import annotations

import numpy as np


class DisturbanceObserver:
    """d <- clip(d + (v_post - v_prior) / time_constant_s, +-max_m_s2), per filter update."""

    def __init__(self, time_constant_s: float, max_m_s2: float) -> None:
        self.time_constant_s = time_constant_s
        self.max_m_s2 = max_m_s2
        self.accel_ned_m_s2 = np.zeros(3)

    def update(self, vel_prior_ned_m_s: np.ndarray, vel_post_ned_m_s: np.ndarray) -> None:
        """Fold in one update: weighted-mean velocity (3,) m/s before and after the weights."""
        step = (vel_post_ned_m_s - vel_prior_ned_m_s) / self.time_constant_s
        if not np.all(np.isfinite(step)):
            return
        np.clip(self.accel_ned_m_s2 + step, -self.max_m_s2, self.max_m_s2,
                out=self.accel_ned_m_s2)  # fmt: skip

    def reset(self) -> None:
        self.accel_ned_m_s2[:] = 0.0
