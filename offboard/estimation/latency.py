"""The latency of the control loop, measured from the vehicle's response, and the commands in
flight: which command acts on the vehicle at a given vehicle time.

A command answering the sample of vehicle time t_s acts on the vehicle from about t_s + L,
L = downlink + our step + uplink + the autopilot's own delay. Neither clock alone shows L (both
directions can be late by the same amount), but the vehicle's response does: its body rates
follow the commanded rates through the rate loop (first order, time constant tau) L after the
command's time. ``LatencyEstimator`` keeps, for each candidate L on a grid of step_s, a
forgetting sum of the one-step prediction errors of the measured roll and pitch rates under
the commands delayed by that L; the estimate is the candidate with the smallest sum.

Everything runs on the samples' vehicle times (time_boot_ms), no wall clock and no randomness,
so a replay of a flight gives the same estimates.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence

import numpy as np

from offboard.config import LatencyParams
from offboard.model import scalar_kernel as sk

MAX_SAMPLE_GAP_S = 0.2
"""A longer gap between two samples is not used to measure (the rate loop has settled)."""


THRUST_LINEAR = (0.1, 0.9)
"""Samples are used while the latest command's thrust is within these bounds (normalized)."""
CONTRAST = 0.1
"""A longer latency is taken only when its error sum is more than this fraction below the
errors of every shorter one."""
HYSTERESIS = 0.02
"""The estimate moves to a longer latency only when its error sum is this fraction lower."""
RESPONSE_WINDOW_S = 0.5
"""Time constant (s) of the mean squares of the measured and commanded rates the gate compares."""
RESPONSE_FRACTION = 0.3
"""Samples are used only while the measured roll and pitch rates' RMS is at least this fraction
of the commanded ones' (over RESPONSE_WINDOW_S): on the ground, or held by it during a takeoff,
the vehicle does not turn whatever is commanded, and every shorter latency would look wrong."""
EXCITED_RAD_S = 0.05
"""Commanded rates with an RMS below this (rad/s) excite nothing; the gate stays as it was."""


class CommandHistory:
    """Commands sent, by the vehicle time of the sample each answers (s), and what acted before.

    ``at(t_s)``: the command (4,) with the latest stamp <= t_s (the initial one before all).
    ``keep_s``: how far back commands are kept (older ones are dropped, except the latest of
    them, which still acts until the next). Each command's roll and pitch rates are kept as
    Python floats too, for ``mean_rates`` (the estimator's per-step path).
    """

    def __init__(self, initial: np.ndarray, keep_s: float) -> None:
        self.keep_s = keep_s
        self._t: list[float] = []
        self._u: list[np.ndarray] = []
        self._rp: list[tuple[float, float]] = []  # (roll, pitch) rate of each of _u, rad/s
        # _area_r[k], _area_p[k]: the roll and pitch rates of _u[k - 1] times the time to the
        # next stamp, _t[k] - _t[k - 1] (rad); _area_r[0] unused: the terms of mean_rates' sums
        self._area_r: list[float] = []
        self._area_p: list[float] = []
        self._initial = np.array(initial, dtype=float)
        self._initial_rp = _roll_pitch(self._initial)

    def add(self, t_s: float, u: np.ndarray) -> None:
        cmd = np.array(u, dtype=float)
        t, rp = self._t, self._rp
        if t and t_s <= t[-1]:
            self._u[-1] = cmd  # a second command for the same sample
            rp[-1] = _roll_pitch(cmd)
            return
        if t:
            h = t_s - t[-1]
            self._area_r.append(rp[-1][0] * h)
            self._area_p.append(rp[-1][1] * h)
        else:
            self._area_r.append(0.0)
            self._area_p.append(0.0)
        t.append(t_s)
        self._u.append(cmd)
        rp.append(_roll_pitch(cmd))
        cut = bisect.bisect_left(t, t_s - self.keep_s) - 1
        if cut > 0:
            self._initial = self._u[cut - 1]
            self._initial_rp = rp[cut - 1]
            for kept in (t, self._u, rp, self._area_r, self._area_p):
                del kept[:cut]

    def at(self, t_s: float) -> np.ndarray:
        i = bisect.bisect_right(self._t, t_s)
        return self._u[i - 1] if i > 0 else self._initial

    def changes(self, t0_s: float, t1_s: float) -> list[float]:
        """Stamps within (t0_s, t1_s): where the command in effect changes."""
        lo = bisect.bisect_right(self._t, t0_s)
        hi = bisect.bisect_left(self._t, t1_s)
        return self._t[lo:hi]

    def segments(self, t0_s: float, t1_s: float, delay_s: float) -> list[tuple[np.ndarray, float]]:
        """The commands acting on the vehicle over [t0_s, t1_s) when each acts delay_s after its
        stamp: (command (4,), duration s) in time order."""
        out: list[tuple[np.ndarray, float]] = []
        t = t0_s
        u = self.at(t0_s - delay_s)
        for c in self.changes(t0_s - delay_s, t1_s - delay_s):
            edge = c + delay_s
            if edge > t:
                out.append((u, edge - t))
                t = edge
            # The command stamped c, not at(edge - delay_s): (c + d) - d can round below c.
            u = self.at(c)
        if t1_s > t:
            out.append((u, t1_s - t))
        return out

    def means(self, t0_s: float, t1_s: float, delays_s: np.ndarray) -> np.ndarray:
        """The mean command (M, 4) acting over [t0_s, t1_s) under each delay in delays_s (M,):
        the integral of the command stamped before s over s in [t0_s - d, t1_s - d), divided
        by t1_s - t0_s (> 0), all delays at once (what ``segments`` gives, summed). The
        vectorized form of ``mean_rates``, which equals its rate columns bit for bit."""
        d = np.asarray(delays_s, dtype=float)
        # Only the commands acting somewhere in [t0_s - max d, t1_s - min d) count.
        lo = max(bisect.bisect_right(self._t, t0_s - float(d.max())) - 1, 0)
        hi = bisect.bisect_right(self._t, t1_s - float(d.min()))
        if hi <= lo:
            return np.broadcast_to(self.at(t0_s - float(d.max())), (d.size, 4)).copy()
        stamps = np.array(self._t[lo:hi])
        # u_before[j]: the command acting before stamps[j] (j = 0: the one before them all,
        # used only when lo = 0, where it is _initial); area[j]: the integral of the command
        # from stamps[0] to stamps[j - 1] (0 for j = 0, 1).
        u_before = np.array([self._u[lo - 1] if lo > 0 else self._initial, *self._u[lo:hi]])
        area = np.zeros((stamps.size + 1, 4))
        np.cumsum(u_before[1:-1] * (stamps[1:] - stamps[:-1])[:, None], axis=0, out=area[2:])
        ends = np.concatenate((t0_s - d, t1_s - d))
        i = np.searchsorted(stamps, ends, side="right")  # stamps <= each end
        since = (ends - stamps[np.maximum(i - 1, 0)])[:, None]
        integral = area[i] + u_before[i] * since
        return (integral[d.size :] - integral[: d.size]) / (t1_s - t0_s)

    def mean_rates(
        self, t0_s: float, t1_s: float, delays_s: Sequence[float]
    ) -> list[tuple[float, float]]:
        """``means(t0_s, t1_s, delays_s)[:, 1:3]`` bit for bit, as (roll, pitch) rad/s per
        delay, in Python floats: the same products, sums and quotients in the same order
        (numpy's cumsum and elementwise operations round each as Python does), without the
        ~20 small-array numpy calls (for 31 delays: 4x quicker here, measured)."""
        t = self._t
        d_max, d_min = max(delays_s), min(delays_s)
        lo = max(bisect.bisect_right(t, t0_s - d_max) - 1, 0)
        hi = bisect.bisect_right(t, t1_s - d_min)
        if hi <= lo:
            u = self.at(t0_s - d_max)
            return [(float(u[1]), float(u[2]))] * len(delays_s)
        rp = self._rp
        # before[j] (j = 0..n): the command acting before t[lo + j] (j = 0: the one before
        # them all); area[j]: its integral from t[lo] to t[lo + j - 1] (0.0 for j = 0, 1),
        # accumulated as numpy's cumsum does (the first term alone, then one add each).
        before = rp[lo - 1 : hi] if lo > 0 else [self._initial_rp, *rp[lo:hi]]
        area_r = [0.0, 0.0, *itertools.accumulate(self._area_r[lo + 1 : hi])]
        area_p = [0.0, 0.0, *itertools.accumulate(self._area_p[lo + 1 : hi])]
        span = t1_s - t0_s
        first = t[lo]
        out = []
        bisect_right = bisect.bisect_right
        for delay in delays_s:
            e0, e1 = t0_s - delay, t1_s - delay
            i0 = bisect_right(t, e0, lo, hi) - lo
            i1 = bisect_right(t, e1, lo, hi) - lo
            s0 = e0 - (t[lo + i0 - 1] if i0 else first)
            s1 = e1 - (t[lo + i1 - 1] if i1 else first)
            b0, b1 = before[i0], before[i1]
            out.append(
                (
                    ((area_r[i1] + b1[0] * s1) - (area_r[i0] + b0[0] * s0)) / span,
                    ((area_p[i1] + b1[1] * s1) - (area_p[i0] + b0[1] * s0)) / span,
                )
            )
        return out


def _roll_pitch(u: np.ndarray) -> tuple[float, float]:
    """The roll and pitch rate (rad/s) of a command (4,), as Python floats."""
    return float(u[1]), float(u[2])


class LatencyEstimator:
    """The loop latency L (s) on a grid of step_s up to params.max_s, from the body rates.

    ``observe(t_s, rates, history)`` folds one sample in; ``latency_s`` is the current estimate
    (params.latency_s until window_s of usable samples have been seen, and for mode "fixed").
    ``rate_time_constant_s``: the model's rate loop tau (s).
    """

    def __init__(self, params: LatencyParams, step_s: float, rate_time_constant_s: float) -> None:
        self.params = params
        self.step_s = step_s
        self.tau_s = rate_time_constant_s
        n = math.floor(params.max_s / step_s + 1e-9) + 1
        self.candidates_s = step_s * np.arange(n)
        self._candidates = self.candidates_s.tolist()
        self._sum = [0.0] * n  # the forgetting sums of squared errors, one per candidate
        self._seen_s = 0.0
        self._prev: tuple[float, list[float]] | None = None  # (t_s, rates rad/s) of the last
        self._best = self._quantized(params.latency_s)
        self.samples = 0  # samples used to measure
        self.unresponsive = 0  # samples not used: the vehicle did not follow the rates commanded
        self._ms_measured = 0.0  # mean squares (rad/s)^2 of the roll and pitch rates
        self._ms_commanded = 0.0
        self._responds = False

    def _quantized(self, latency_s: float) -> int:
        return round(min(max(latency_s, 0.0), self.params.max_s) / self.step_s)

    @property
    def raw_latency_s(self) -> float:
        """The best candidate (s), before min_s is applied."""
        return float(self.candidates_s[self._best])

    @property
    def latency_s(self) -> float:
        """The latency to model (s): 0 below params.min_s."""
        if self.params.mode == "off":
            return 0.0
        value = self.raw_latency_s if self.params.mode == "measured" else self.params.latency_s
        if self.params.mode == "fixed":
            value = float(self.candidates_s[self._quantized(value)])
        return value if value >= self.params.min_s else 0.0

    def observe(
        self, t_s: float, rates_frd_rad_s: np.ndarray | None, history: CommandHistory
    ) -> None:
        """One sample of vehicle time t_s with its measured body rates (3,) rad/s, or None.

        Per candidate in Python floats (31 of them by default): each product, sum and square
        as numpy's elementwise operations round it, in the same order, so the sums, and the
        estimate, are those of the array form (tests/test_core_latency.py compares them)."""
        if self.params.mode != "measured" or rates_frd_rad_s is None:
            return
        rates = np.asarray(rates_frd_rad_s, dtype=float)
        now = rates.tolist()
        prev = self._prev
        if prev is not None and prev[1] == now:
            return  # the same ATTITUDE paired again: no new measurement of the rates
        self._prev = (t_s, now)
        if prev is None:
            return
        dt = t_s - prev[0]
        if not 0.0 < dt <= MAX_SAMPLE_GAP_S:
            return
        thrust = history.at(t_s)[0]
        if not THRUST_LINEAR[0] <= thrust <= THRUST_LINEAR[1]:
            return  # near a thrust limit the rotors saturate and the rates lag for that reason
        a = sk.exp(-dt / self.tau_s)
        # The commanded roll and pitch rates in effect over (t_prev, t] under each candidate L,
        # averaged over the interval as the rate loop sees them (piecewise constant).
        cmd = self.mean_rate_commands(history, prev[0], t_s)
        if not self._follows(dt, rates[:2], np.array(cmd[0], dtype=float)):
            self.unresponsive += 1
            return
        # prediction a * prev + (1 - a) * cmd, its squared error summed over roll and pitch
        # (numpy's sum of two: the first plus the second), folded into the forgetting sums
        ap_r, ap_p = a * prev[1][0], a * prev[1][1]
        b = 1.0 - a
        m_r, m_p = now[0], now[1]
        forget = sk.exp(-dt / self.params.window_s)
        s = self._sum
        for j, (c_r, c_p) in enumerate(cmd):
            e_r = m_r - (ap_r + b * c_r)
            e_p = m_p - (ap_p + b * c_p)
            s[j] = s[j] * forget + (e_r * e_r + e_p * e_p)
        self._seen_s += dt
        self.samples += 1
        if self._seen_s < self.params.window_s:
            return
        # The shortest latency that explains the rates about as well as the best: where the
        # commands hardly vary (a rate limit held, a hover) the sums are flat and this is 0.
        bound = (1.0 + CONTRAST) * min(s)
        best = next(j for j, v in enumerate(s) if v <= bound)
        if s[best] < (1.0 - HYSTERESIS) * s[self._best] or best < self._best:
            self._best = best

    def _follows(self, dt_s: float, measured: np.ndarray, commanded: np.ndarray) -> bool:
        """Whether the vehicle's rates follow the commanded ones (RMS ratio over
        RESPONSE_WINDOW_S; unchanged while the commands excite nothing)."""
        keep = sk.exp(-dt_s / RESPONSE_WINDOW_S)
        self._ms_measured = keep * self._ms_measured + (1.0 - keep) * _sum_sq(measured)
        self._ms_commanded = keep * self._ms_commanded + (1.0 - keep) * _sum_sq(commanded)
        if self._ms_commanded >= EXCITED_RAD_S**2:
            self._responds = self._ms_measured >= RESPONSE_FRACTION**2 * self._ms_commanded
        return self._responds

    def mean_rate_commands(
        self, history: CommandHistory, t0_s: float, t1_s: float
    ) -> Sequence[Sequence[float]] | np.ndarray:
        """The commanded roll and pitch rates (M, 2) rad/s averaged over [t0_s, t1_s) as the
        rate loop sees them under each candidate latency (``CommandHistory.mean_rates``: a
        list of (roll, pitch); a subclass may return an (M, 2) array)."""
        return history.mean_rates(t0_s, t1_s, self._candidates)


def _sum_sq(v: np.ndarray) -> float:
    """v . v of a short vector, summed in index order (a BLAS ddot's order is the CPU's)."""
    total = 0.0
    for x in v.tolist():
        total += x * x
    return total
