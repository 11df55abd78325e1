"""What one flight achieved: one typed summary for simulate, fly and replay, one reach rule.

A flight *reached* its target when the distance came within ``REACH_RADIUS_M`` and stayed
there at least ``REACH_HOLD_S`` (offboard.config); ``time_to_target_s`` counts from the start
of control to the start of that stay.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offboard.config import REACH_HOLD_S, REACH_RADIUS_M, Config
from offboard.metrics import percentiles_ms, target_stay

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class FlightSummary:
    """The figures every flight has, plus ``extra``: what only one kind of flight has (the live
    link's counters, the headless world's checks), in the order it is reported.

    Distances in m, times in s (vehicle or simulated time), thrust 0..1, step times in ms.
    """

    reached: bool
    time_to_target_s: float | None
    final_distance_m: float | None
    max_thrust: float | None
    min_thrust: float | None
    nan_commands: int
    seed: int
    steps: int
    controller_step_ms: dict[str, float | None]
    target_ned_m: Vec3
    controller: str
    particles: int
    horizon: int
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The --json summary: the common keys, then ``extra``'s."""
        return {
            "reached": self.reached,
            "time_to_target_s": self.time_to_target_s,
            "final_distance_m": self.final_distance_m,
            "max_thrust": self.max_thrust,
            "min_thrust": self.min_thrust,
            "nan_commands": self.nan_commands,
            "seed": self.seed,
            "steps": self.steps,
            "controller_step_ms": self.controller_step_ms,
            "target_ned_m": [float(x) for x in self.target_ned_m],
            "particles": self.particles,
            "horizon": self.horizon,
            "controller": self.controller,
            **self.extra,
        }


def summarize_flight(
    t_s: np.ndarray | Sequence[float],
    pos_ned_m: np.ndarray | Sequence[np.ndarray],
    thrust: np.ndarray | Sequence[float],
    target_ned_m: Vec3 | np.ndarray,
    *,
    dt_s: float,
    t0_s: float | None,
    step_ms: np.ndarray | Sequence[float],
    nan_commands: int,
    seed: int,
    cfg: Config,
    extra: Mapping[str, Any] | None = None,
) -> FlightSummary:
    """The summary of a flight sampled at t_s (T,) s with positions (T, 3) m NED and thrust (T,).

    dt_s: the sample period (a stay lasts to its last sample plus dt_s). t0_s: when control
    started (time_to_target_s counts from it); None: the first sample.
    """
    target = np.asarray(target_ned_m, dtype=float)
    t = np.asarray(t_s, dtype=float)
    n = t.size
    dist = np.linalg.norm(np.asarray(pos_ned_m, dtype=float).reshape(n, 3) - target, axis=1)
    reached, t_enter = (
        target_stay(t, dist, REACH_RADIUS_M, REACH_HOLD_S, dt_s) if n else (False, None)
    )
    t0 = t0_s if t0_s is not None else (float(t[0]) if n else None)
    thrust_a = np.asarray(thrust, dtype=float)
    return FlightSummary(
        reached=bool(reached),
        time_to_target_s=(
            float(t_enter - t0) if reached and t_enter is not None and t0 is not None else None
        ),
        final_distance_m=float(dist[-1]) if n else None,
        max_thrust=float(np.max(thrust_a)) if n else None,
        min_thrust=float(np.min(thrust_a)) if n else None,
        nan_commands=int(nan_commands),
        seed=seed,
        steps=n,
        controller_step_ms=percentiles_ms(np.asarray(step_ms, dtype=float)),
        target_ned_m=(float(target[0]), float(target[1]), float(target[2])),
        controller=cfg.controller,
        particles=cfg.filter.particles,
        horizon=cfg.planner.horizon,
        extra=dict(extra or {}),
    )


def latency_figures(
    sample_t_s: np.ndarray | Sequence[float],
    received_s: np.ndarray | Sequence[float],
    vehicle_now_t_s: np.ndarray | Sequence[float],
    modelled_latency_s: np.ndarray | Sequence[float],
) -> dict[str, Any]:
    """The latency figures of a live flight, per controlled sample (all (T,)).

    sample_t_s: the sample's vehicle time (time_boot_ms), s. received_s: when it was received,
    on our monotonic clock, s. vehicle_now_t_s: the newest vehicle time any message had shown
    by then (ATTITUDE, LOCAL_POSITION_NED), s. modelled_latency_s: the sample-to-command latency
    the controller modelled at that step (cfg.latency), s.

    - ``sample_age_ms``: how much older than the freshest sample of the flight each sample was
      on receipt (received - sample time, less its minimum): queueing and jitter on the way to
      us, p50/p99; the fixed part of the link's delay is not visible from one clock;
      ``vehicle_clock_rate_error_ppm``: how much faster the vehicle's clock ran than ours
      (the trend taken out of the ages first);
    - ``sample_behind_vehicle_ms``: how far the vehicle's clock had moved past the sample when
      it was answered (another message already newer), p50/p99;
    - ``command_latency_s``: the controller's latency at the last step, and its p50 over the
      flight (sample time to the command acting, measured from the vehicle's response).
    """
    t = np.asarray(sample_t_s, dtype=float)
    rx = np.asarray(received_s, dtype=float)
    now = np.asarray(vehicle_now_t_s, dtype=float)
    lat = np.asarray(modelled_latency_s, dtype=float)
    out: dict[str, Any] = {
        "sample_age_ms": percentiles_ms(np.empty(0)),
        "sample_behind_vehicle_ms": percentiles_ms(np.empty(0)),
        "command_latency_s": None,
        "command_latency_p50_s": None,
        "vehicle_clock_rate_error_ppm": None,
    }
    if t.size and rx.size == t.size:
        offset = rx - t
        if t.size >= 10 and np.ptp(t) > 0:
            # The two clocks need not run at the same rate (a SITL slower than real time):
            # the offset's linear trend is the rate difference, not a delay.
            slope, icpt = np.polyfit(t - t[0], offset, 1)
            offset = offset - (icpt + slope * (t - t[0]))
            out["vehicle_clock_rate_error_ppm"] = round(float(-slope) * 1e6, 1)
        out["sample_age_ms"] = percentiles_ms((offset - np.min(offset)) * 1e3)
    if t.size and now.size == t.size:
        out["sample_behind_vehicle_ms"] = percentiles_ms(np.maximum(now - t, 0.0) * 1e3)
    if lat.size:
        out["command_latency_s"] = round(float(lat[-1]), 3)
        out["command_latency_p50_s"] = round(float(np.median(lat)), 3)
    return out
