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
import math

import numpy as np

from offboard.config import LatencyParams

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
    them, which still acts until the next).
    """

    def __init__(self, initial: np.ndarray, keep_s: float) -> None:
        self.keep_s = keep_s
        self._t: list[float] = []
        self._u: list[np.ndarray] = []
        self._initial = np.array(initial, dtype=float)
        # The same stamps and commands as arrays, _t[i] at _tb[_off + i] (``means`` slices
        # them), and the command acting before them all (_initial) at _ub[_off - 1].
        self._tb = np.empty(64)
        self._ub = np.empty((64, 4))
        self._ub[0] = self._initial
        self._off = 1

    def add(self, t_s: float, u: np.ndarray) -> None:
        cmd = np.array(u, dtype=float)
        n = len(self._t)
        if n and t_s <= self._t[-1]:
            self._u[-1] = cmd  # a second command for the same sample
            self._ub[self._off + n - 1] = cmd
            return
        self._t.append(t_s)
        self._u.append(cmd)
        off = self._off
        if off + n == self._tb.shape[0]:  # full: move the kept ones down, or grow
            if 4 * (n + 1) > 3 * self._tb.shape[0]:  # to 4x what is kept: moves stay rare
                cap = 4 * (n + 1)
                tb, ub = np.empty(cap), np.empty((cap, 4))
                tb[1 : n + 1] = self._tb[off : off + n]
                ub[: n + 1] = self._ub[off - 1 : off + n]
                self._tb, self._ub = tb, ub
            else:  # in place (numpy copies overlapping slices as if through a buffer)
                self._tb[1 : n + 1] = self._tb[off : off + n]
                self._ub[: n + 1] = self._ub[off - 1 : off + n]
            self._off = 1
        self._tb[self._off + n] = t_s
        self._ub[self._off + n] = cmd
        cut = bisect.bisect_left(self._t, t_s - self.keep_s) - 1
        if cut > 0:
            self._initial = self._u[cut - 1]
            del self._t[:cut]
            del self._u[:cut]
            self._off += cut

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
        by t1_s - t0_s (> 0), all delays at once (what ``segments`` gives, summed)."""
        d = np.asarray(delays_s, dtype=float)
        # Only the commands acting somewhere in [t0_s - max d, t1_s - min d) count.
        lo = max(bisect.bisect_right(self._t, t0_s - float(d.max())) - 1, 0)
        hi = bisect.bisect_right(self._t, t1_s - float(d.min()))
        if hi <= lo:
            return np.broadcast_to(self.at(t0_s - float(d.max())), (d.size, 4)).copy()
        off = self._off
        stamps = self._tb[off + lo : off + hi]
        # u_before[j]: the command acting before stamps[j] (j = 0: the one before them all,
        # used only when lo = 0, where it is _initial); area[j]: the integral of the command
        # from stamps[0] to stamps[j - 1] (0 for j = 0, 1).
        u_before = self._ub[off + lo - 1 : off + hi]
        area = np.zeros((stamps.size + 1, 4))
        np.cumsum(u_before[1:-1] * (stamps[1:] - stamps[:-1])[:, None], axis=0, out=area[2:])
        ends = np.concatenate((t0_s - d, t1_s - d))
        i = np.searchsorted(stamps, ends, side="right")  # stamps <= each end
        since = (ends - stamps[np.maximum(i - 1, 0)])[:, None]
        integral = area[i] + u_before[i] * since
        return (integral[d.size :] - integral[: d.size]) / (t1_s - t0_s)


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
        self._sum = np.zeros(n)
        self._seen_s = 0.0
        self._prev: tuple[float, np.ndarray] | None = None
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
        """One sample of vehicle time t_s with its measured body rates (3,) rad/s, or None."""
        if self.params.mode != "measured" or rates_frd_rad_s is None:
            return
        rates = np.asarray(rates_frd_rad_s, dtype=float)
        prev = self._prev
        if prev is not None and prev[1].tolist() == rates.tolist():
            return  # the same ATTITUDE paired again: no new measurement of the rates
        self._prev = (t_s, rates.copy())
        if prev is None:
            return
        dt = t_s - prev[0]
        if not 0.0 < dt <= MAX_SAMPLE_GAP_S:
            return
        thrust = history.at(t_s)[0]
        if not THRUST_LINEAR[0] <= thrust <= THRUST_LINEAR[1]:
            return  # near a thrust limit the rotors saturate and the rates lag for that reason
        a = math.exp(-dt / self.tau_s)
        # The commanded roll and pitch rates in effect over (t_prev, t] under each candidate L,
        # averaged over the interval as the rate loop sees them (piecewise constant).
        cmd = self.mean_rate_commands(history, prev[0], t_s)
        if not self._follows(dt, rates[:2], cmd[0]):
            self.unresponsive += 1
            return
        pred = a * prev[1][:2] + (1.0 - a) * cmd
        err = np.sum((rates[:2] - pred) ** 2, axis=1)
        forget = math.exp(-dt / self.params.window_s)
        self._sum = self._sum * forget + err
        self._seen_s += dt
        self.samples += 1
        if self._seen_s < self.params.window_s:
            return
        # The shortest latency that explains the rates about as well as the best: where the
        # commands hardly vary (a rate limit held, a hover) the sums are flat and this is 0.
        s = self._sum
        good = np.flatnonzero(s <= (1.0 + CONTRAST) * s.min())
        best = int(good[0])
        if s[best] < (1.0 - HYSTERESIS) * s[self._best] or best < self._best:
            self._best = best

    def _follows(self, dt_s: float, measured: np.ndarray, commanded: np.ndarray) -> bool:
        """Whether the vehicle's rates follow the commanded ones (RMS ratio over
        RESPONSE_WINDOW_S; unchanged while the commands excite nothing)."""
        keep = math.exp(-dt_s / RESPONSE_WINDOW_S)
        self._ms_measured = keep * self._ms_measured + (1.0 - keep) * float(measured @ measured)
        self._ms_commanded = keep * self._ms_commanded + (1.0 - keep) * float(commanded @ commanded)
        if self._ms_commanded >= EXCITED_RAD_S**2:
            self._responds = self._ms_measured >= RESPONSE_FRACTION**2 * self._ms_commanded
        return self._responds

    def mean_rate_commands(self, history: CommandHistory, t0_s: float, t1_s: float) -> np.ndarray:
        """The commanded roll and pitch rates (M, 2) rad/s averaged over [t0_s, t1_s) as the
        rate loop sees them under each candidate latency."""
        return history.means(t0_s, t1_s, self.candidates_s)[:, 1:3]
