"""The ``now`` a flight's session runs its timers on: the wall clock, or in lockstep the vehicle's.

In lockstep the stub vehicle advances one telemetry period per answering setpoint, as fast as
the two programs go. Timers on the wall clock (the setpoint lead before OFFBOARD, ACK timeouts)
would then see a different number of vehicle frames on every run; on the vehicle's clock the
same seed gives the same flight, frame for frame. A silent vehicle must still time out, so
after ``stall_s`` of wall time without a new sample the lockstep clock follows the wall clock,
counting the whole silence (the stall allowance included): once the patience is spent, the
session's silence and telemetry timers see what a real-time session would, only ``stall_s``
later, and a vehicle killed in lockstep ends the flight within stall_s + its deadline.
"""

from __future__ import annotations

import math


class SessionClock:
    """Seconds for ``Session``'s ``now``: wall clock (real time) or vehicle-driven (lockstep).

    ``sample(t_s, wall_s)`` is called with each new telemetry sample's vehicle time (s) and the
    wall time (monotonic s) of its arrival; ``now(wall_s)`` gives the session's time. In
    lockstep a sample advances the clock by its step in vehicle time, when that step is positive
    and at most ``max_step_s`` (a jump of the vehicle's clock, a reboot or a spoofed stamp does
    not move the timers); with no sample for more than ``stall_s`` of wall time the clock runs
    on the wall from the last sample's arrival (it jumps by stall_s when the stall is declared).
    """

    def __init__(
        self, lockstep: bool, wall0_s: float, stall_s: float = 0.25, max_step_s: float = 1.0
    ) -> None:
        self.lockstep = lockstep
        self.stall_s = stall_s
        self.max_step_s = max_step_s
        self._base_s = 0.0
        self._wall_last_s = wall0_s
        self._t_last_s: float | None = None

    def now(self, wall_s: float) -> float:
        if not self.lockstep:
            return wall_s
        silent_s = wall_s - self._wall_last_s
        return self._base_s + (silent_s if silent_s > self.stall_s else 0.0)

    @property
    def started(self) -> bool:
        """A sample has come: the vehicle's clock runs (lockstep)."""
        return self._t_last_s is not None

    def stalled(self, wall_s: float) -> bool:
        """Lockstep: no new sample for more than stall_s of wall time (the wall drives now)."""
        return self.lockstep and wall_s - self._wall_last_s > self.stall_s

    def sample(self, t_s: float, wall_s: float) -> None:
        if not self.lockstep or not math.isfinite(t_s):
            return
        self._base_s = self.now(wall_s)
        if self._t_last_s is not None and 0.0 < t_s - self._t_last_s <= self.max_step_s:
            self._base_s += t_s - self._t_last_s
        self._t_last_s = t_s
        self._wall_last_s = wall_s
