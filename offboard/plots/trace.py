"""What a flight figure draws: positions, commands and limits on one time origin.

Every time is seconds since control start (the first sample the controller answered);
``t0_boot_s`` keeps the vehicle's boot time of that instant for the axis label. Positions are
local NED metres; the figures draw altitude up (-D).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from offboard.config import REACH_HOLD_S, REACH_RADIUS_M
from offboard.metrics import target_stay

GAP_FACTOR = 3.0  # a sample interval longer than this times the median one is a telemetry gap


@dataclass(frozen=True)
class Series:
    """Positions over time: t_s (N,) s since control start, ned_m (N, 3) local NED m."""

    t_s: np.ndarray
    ned_m: np.ndarray
    label: str


@dataclass(frozen=True)
class FlightTrace:
    """One flight (or replay, or simulation) ready to draw.

    paths: true path first when there is one, then the reported/measured path and the
    controller's estimate (any may be missing). cmd_t_s (K,) s, thrust (K,) 0..1, rates_frd_rad_s
    (K, 3): the commands sent. thrust_limits: the box thrust is clamped to (0..1);
    max_rate_rad_s (3,): the rate clamp. hover_thrust: normalized thrust that balances gravity.
    reached_s: when the flight reached the target (the summary's rule), None if it did not.
    break_gaps: draw lines broken at telemetry gaps (replay of a recorded log).
    """

    title: str
    target_ned_m: np.ndarray
    paths: tuple[Series, ...]
    cmd_t_s: np.ndarray
    thrust: np.ndarray
    rates_frd_rad_s: np.ndarray
    hover_thrust: float | None
    max_rate_rad_s: np.ndarray
    thrust_limits: tuple[float, float] = (0.0, 1.0)
    reached_s: float | None = None
    t0_boot_s: float | None = None
    break_gaps: bool = False
    reach_radius_m: float = REACH_RADIUS_M

    @property
    def time_label(self) -> str:
        if self.t0_boot_s is None:
            return "time since control start [s]"
        return f"time since control start [s] (control started at boot time {self.t0_boot_s:.3f} s)"


def reached_time(
    t_s: np.ndarray, ned_m: np.ndarray, target_ned_m: np.ndarray, dt_s: float
) -> float | None:
    """When the distance entered the reach radius and stayed REACH_HOLD_S (the summary's rule)."""
    if t_s.size == 0:
        return None
    dist = np.linalg.norm(ned_m - target_ned_m, axis=1)
    ok, t_enter = target_stay(t_s, dist, REACH_RADIUS_M, REACH_HOLD_S, dt_s)
    return float(t_enter) if ok and t_enter is not None else None


def break_at_gaps(
    t_s: np.ndarray, values: np.ndarray, factor: float = GAP_FACTOR
) -> tuple[np.ndarray, np.ndarray]:
    """(t, values) with a NaN row inserted wherever dt > factor x the median dt.

    values is (N,) or (N, k); matplotlib breaks a line at NaN, so a gap is not drawn across."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    if t.size < 3:
        return t, v
    dt = np.diff(t)
    med = float(np.median(dt))
    if not np.isfinite(med) or med <= 0:
        return t, v
    gaps = np.flatnonzero(dt > factor * med) + 1
    if gaps.size == 0:
        return t, v
    t_out = np.insert(t, gaps, np.nan)
    v_out = np.insert(v, gaps, np.nan, axis=0)
    return t_out, v_out
