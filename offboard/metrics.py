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


SATURATION_BAND = 0.01  # a component within 1 % of its range from a limit counts as at it


def saturated_fraction(commands: np.ndarray, low: np.ndarray, high: np.ndarray) -> float:
    """Fraction of commands (K, 4) with any component at its limit (low, high (4,)), 0..1.

    "At" means within SATURATION_BAND of the component's range: an average of clipped samples
    (the improved planner's) sits just inside a limit it is pressed against, never on it.
    """
    c = np.asarray(commands, dtype=float)
    if c.shape[0] == 0:
        return 0.0
    band = SATURATION_BAND * (high - low)
    at_limit = (c <= low + band) | (c >= high - band)
    return float(np.mean(np.any(at_limit, axis=1)))


def total_variation_per_s(commands: np.ndarray, duration_s: float) -> float:
    """Sum over consecutive commands (K, 4) of |delta thrust| + |delta p| + |delta q| +
    |delta r|, divided by duration_s: 1/s for the thrust part, rad/s^2 for the rates."""
    c = np.asarray(commands, dtype=float)
    if c.shape[0] < 2 or duration_s <= 0:
        return 0.0
    return float(np.abs(np.diff(c, axis=0)).sum() / duration_s)


def rms(values: np.ndarray) -> float:
    """Root mean square of values (T,); 0 for none."""
    a = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(a * a))) if a.size else 0.0
