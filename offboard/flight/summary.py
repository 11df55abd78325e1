"""What one flight achieved: one typed summary for simulate, fly and replay, one reach rule.

A flight *reached* its target when the distance came within ``REACH_RADIUS_M`` and stayed
there, to the end of the flight, at least ``REACH_HOLD_S`` (offboard.config): the final stay
counts, so ``reached`` implies ``final_distance_m <= REACH_RADIUS_M`` by construction (before
issue 12 any earlier stay counted, and a flight could end "reached" 5 m away).
``time_to_target_s`` counts from the start of control to the start of that stay.

``FlightStats`` computes the same summary from a stream of steps in bounded memory (the live
loop's: a fixed-size histogram for the step and loop times, the reach rule as a running stay,
the hover estimate over a tail of fixed length), so an hour of flight holds no per-step lists.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offboard.config import REACH_HOLD_S, REACH_RADIUS_M, Config
from offboard.metrics import percentiles_ms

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
    stay = ReachTracker(dt_s)
    for ti, di in zip(t.tolist(), dist.tolist(), strict=True):
        stay.add(ti, di)
    reached, t_enter = stay.reached, stay.entered_s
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


COUNTERS = ("rejected_observations", "filter_resets", "filter_resamples", "held_resets")


def controller_counters(controller: object) -> dict[str, int | None]:
    """What the controller counted over the flight (None where it does not count it):
    ``rejected_observations`` (non-finite or not newer), ``filter_resets`` (gaps longer than
    filter.max_gap_s), ``filter_resamples``, ``held_resets`` (the vehicle held still while the
    filter moved: on the ground), ``latency_unresponsive_samples`` (samples the latency estimate
    left out because the rates did not follow the commands)."""
    out: dict[str, int | None] = {}
    for name in COUNTERS:
        value = getattr(controller, name, None)
        out[name] = int(value) if isinstance(value, int) else None
    latency = getattr(controller, "latency", None)
    value = getattr(latency, "unresponsive", None)
    out["latency_unresponsive_samples"] = int(value) if isinstance(value, int) else None
    return out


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


class ReachTracker:
    """The reach rule on a stream of (t s, distance m): the final stay within REACH_RADIUS_M,
    from its first sample to its last plus one period dt_s, of at least REACH_HOLD_S.

    O(1) memory. A non-finite distance is outside.
    """

    def __init__(
        self, dt_s: float, radius_m: float = REACH_RADIUS_M, hold_s: float = REACH_HOLD_S
    ) -> None:
        self.dt_s, self.radius_m, self.hold_s = dt_s, radius_m, hold_s
        self._start_s: float | None = None
        self._last_s: float | None = None

    def add(self, t_s: float, distance_m: float) -> None:
        if distance_m <= self.radius_m:  # False for NaN
            if self._start_s is None:
                self._start_s = t_s
            self._last_s = t_s
        else:
            self._start_s = self._last_s = None

    @property
    def reached(self) -> bool:
        if self._start_s is None or self._last_s is None:
            return False
        return self._last_s - self._start_s + self.dt_s >= self.hold_s - 1e-9

    @property
    def entered_s(self) -> float | None:
        """When the final stay began, when it is long enough; else None."""
        return self._start_s if self.reached else None


class LogHistogram:
    """Percentiles of positive timings (ms) in fixed memory: BINS_PER_DECADE log-spaced bins
    from LOW_MS to HIGH_MS (below and above go to the end bins); a percentile is its bin's
    geometric centre, within 1.2 % of the true figure (10 ** (1 / (2 * 100)) - 1)."""

    LOW_MS = 1e-3
    HIGH_MS = 1e6
    BINS_PER_DECADE = 100

    def __init__(self) -> None:
        decades = math.log10(self.HIGH_MS / self.LOW_MS)
        self._counts = np.zeros(round(decades * self.BINS_PER_DECADE) + 2, dtype=np.int64)
        self.count = 0
        self.max_ms: float | None = None

    def add(self, value_ms: float) -> None:
        if not math.isfinite(value_ms):
            return
        if value_ms <= self.LOW_MS:
            i = 0
        else:
            i = 1 + int(math.log10(value_ms / self.LOW_MS) * self.BINS_PER_DECADE)
            i = min(i, self._counts.size - 1)
        self._counts[i] += 1
        self.count += 1
        self.max_ms = value_ms if self.max_ms is None else max(self.max_ms, value_ms)

    def percentile(self, q: float) -> float | None:
        """The q-th percentile (0..100), ms; None when empty."""
        if self.count == 0:
            return None
        rank = max(1, math.ceil(q / 100.0 * self.count))
        i = int(np.searchsorted(np.cumsum(self._counts), rank))
        if i == 0:
            return self.LOW_MS
        centre = self.LOW_MS * 10 ** ((i - 0.5) / self.BINS_PER_DECADE)
        return float(min(centre, self.max_ms)) if self.max_ms is not None else float(centre)

    def percentiles_ms(self) -> dict[str, float | None]:
        """{"p50": .., "p99": ..} as offboard.metrics.percentiles_ms gives for a list."""
        return {"p50": self.percentile(50), "p99": self.percentile(99)}


class PeriodCounter:
    """Control periods of period_s with no step, between the first step and the last.

    Steps fall into periods counted from the first step (rounded). A period no step fell in is
    missed, unless an earlier period held two steps: that early step covers the next empty
    period (at most one is banked). So a stream that keeps its rate but not its phase, such as
    PX4 SIH's 100 Hz samples stamped on a 4 ms grid (8, 12 and 16 ms apart), misses nothing,
    while a gap, or a burst after a gap, still counts. ``missed + steps >= periods``.
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.missed = 0
        self._first_t_s: float | None = None
        self._last: int = 0
        self._banked = 0

    def add(self, t_s: float) -> None:
        if self._first_t_s is None:
            self._first_t_s = t_s
            return
        k = round((t_s - self._first_t_s) / self.period_s)
        if k <= self._last:
            self._banked = 1
            return
        empty = k - self._last - 1
        used = min(self._banked, empty)
        self._banked -= used
        self.missed += empty - used
        self._last = k


class FlightStats:
    """What the summary needs, accumulated step by step in bounded memory.

    ``add(t_s, pos_ned_m, thrust, step_ms, nonfinite)`` per controlled step, t_s on a
    continuous, increasing clock (vehicle time with clock jumps removed); ``summary(...)`` gives
    the FlightSummary summarize_flight gives for the same steps (the step times' percentiles
    from a LogHistogram). ``tail`` keeps (t, thrust, extra...) rows of the last ``tail_s``.
    """

    def __init__(self, target_ned_m: Vec3 | np.ndarray, dt_s: float, tail_s: float = 5.0) -> None:
        self.target = np.asarray(target_ned_m, dtype=float).reshape(3)
        self.dt_s = dt_s
        self.tail_s = tail_s
        self.reach = ReachTracker(dt_s)
        self.step_ms = LogHistogram()
        self.steps = 0
        self.nan_commands = 0
        self.first_t_s: float | None = None
        self.last_t_s: float | None = None
        self.final_distance_m: float | None = None
        self.max_thrust: float | None = None
        self.min_thrust: float | None = None
        self.periods = PeriodCounter(dt_s)
        # (t, thrust, *extra) rows of the last tail_s: at most two per control period
        self.tail: deque[tuple[float, ...]] = deque(maxlen=max(2, math.ceil(2 * tail_s / dt_s)))

    def add(
        self,
        t_s: float,
        pos_ned_m: np.ndarray,
        thrust: float,
        step_ms: float,
        nonfinite: bool = False,
        tail: tuple[float, ...] = (),
    ) -> None:
        d = float(np.linalg.norm(np.asarray(pos_ned_m, dtype=float) - self.target))
        if self.first_t_s is None:
            self.first_t_s = t_s
        self.periods.add(t_s)
        self.last_t_s = t_s
        self.steps += 1
        self.reach.add(t_s, d)
        self.final_distance_m = d
        th = float(thrust)
        self.max_thrust = th if self.max_thrust is None else max(self.max_thrust, th)
        self.min_thrust = th if self.min_thrust is None else min(self.min_thrust, th)
        self.step_ms.add(step_ms)
        self.nan_commands += bool(nonfinite)
        self.tail.append((t_s, th, *tail))
        while self.tail and self.tail[0][0] < t_s - self.tail_s:
            self.tail.popleft()

    def summary(
        self, t0_s: float | None, seed: int, cfg: Config, extra: Mapping[str, Any] | None = None
    ) -> FlightSummary:
        reached, t_enter = self.reach.reached, self.reach.entered_s
        t0 = t0_s if t0_s is not None else self.first_t_s
        return FlightSummary(
            reached=reached,
            time_to_target_s=(
                float(t_enter - t0) if reached and t_enter is not None and t0 is not None else None
            ),
            final_distance_m=self.final_distance_m,
            max_thrust=self.max_thrust,
            min_thrust=self.min_thrust,
            nan_commands=self.nan_commands,
            seed=seed,
            steps=self.steps,
            controller_step_ms=self.step_ms.percentiles_ms(),
            target_ned_m=(float(self.target[0]), float(self.target[1]), float(self.target[2])),
            controller=cfg.controller,
            particles=cfg.filter.particles,
            horizon=cfg.planner.horizon,
            extra=dict(extra or {}),
        )
