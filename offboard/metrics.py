"""Flight figures shared by simulate, fly and replay (pure numpy)."""

from __future__ import annotations

import numpy as np


def target_stay(
    t_s: np.ndarray,
    distance_m: np.ndarray,
    radius_m: float = 0.5,
    hold_s: float = 1.0,
    dt_s: float = 0.0,
) -> tuple[bool, float | None]:
    """Whether the distance came within radius_m and stayed there at least hold_s.

    t_s (T,) sample times, distance_m (T,). A stay lasts from its first sample inside to its last
    sample inside plus one sample period dt_s. Returns (reached, start time of the final stay of
    at least hold_s, or None).
    """
    inside = np.asarray(distance_m) <= radius_m
    if not inside.any():
        return False, None
    edges = np.diff(np.concatenate([[0], inside.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    durations = t_s[ends] - t_s[starts] + dt_s
    long_enough = np.flatnonzero(durations >= hold_s - 1e-9)
    if long_enough.size == 0:
        return False, None
    return True, float(t_s[starts[long_enough[-1]]])


def percentiles_ms(samples_ms: np.ndarray) -> dict[str, float | None]:
    """{"p50": .., "p99": ..} of timing samples in ms (None when there are none)."""
    a = np.asarray(samples_ms, dtype=float)
    if a.size == 0:
        return {"p50": None, "p99": None}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99))}
