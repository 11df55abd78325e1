"""The stub's pacing: when the simulated clock may advance, and how far. No I/O, no wall clock.

Every wall time is an argument (``now``, monotonic seconds); simulated times are integer
microseconds (``t_us``, the vehicle's clock).

- real time: simulated time follows the wall clock from an anchor (wall s, sim us); when the
  loop falls more than ``REALTIME_SLIP_S`` behind, the anchor moves (the clock slips rather
  than bursting).
- lockstep: nothing runs until ``start`` (the first valid packet, or ``start_timeout_s`` of
  wall time). Then, after each frame boundary at which a telemetry frame went on the wire
  unanswered, the clock waits for the answer (``answered``), or ``answer_timeout_s`` of wall
  time after which it free-runs in real time until an answer comes.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

MAX_WAIT_S = 0.05  # longest sleep in the loop (signals, stop requests)
MAX_TICKS_PER_CALL = 2000  # keep the socket serviced when the clock runs ahead
REALTIME_SLIP_S = 0.25
HEARTBEAT_WALL_PERIOD_S = 1.0  # lockstep: a HEARTBEAT at least this often in wall time
# lockstep, before the clock starts: a controller starting with us (offboard demo) binds its
# socket a moment after our first HEARTBEAT may have gone to nobody; it should not wait 1 s
DISCOVERY_HEARTBEAT_PERIOD_S = 0.05
FRAMES_KEPT = 64  # lockstep: frames remembered to tell a stale answer


@dataclass(frozen=True)
class Plan:
    """What the loop does now: start the clock, count a lockstep fallback, run up to ``ticks``
    physics steps; ``realtime``: they catch up with the wall clock (then call ``settle``);
    ``paused``: the clock has just paused (lockstep, the controller gone)."""

    start: bool = False
    fell_back: bool = False
    ticks: int = 0
    realtime: bool = False
    paused: bool = False


class Clock:
    """Lockstep or real-time pacing of one vehicle; wall0: monotonic s at creation."""

    def __init__(
        self,
        lockstep: bool,
        answer_timeout_s: float,
        start_timeout_s: float,
        wall0: float,
        pause_after_us: int | None = None,
    ) -> None:
        self.lockstep = lockstep
        self.pause_after_us = pause_after_us  # None: never pause
        self.last_answer_us: int | None = None  # simulated time of the last answer
        self.paused = False
        self.answer_timeout_s = answer_timeout_s
        self.start_timeout_s = start_timeout_s
        self.wall0 = wall0
        self.started = not lockstep
        self.free_run = not lockstep
        self.waiting = False
        self.wait_deadline = 0.0
        self.unanswered = False
        self.frames: deque[int] = deque(maxlen=FRAMES_KEPT)  # time_boot_ms of frames sent
        self.anchor_wall = wall0
        self.anchor_us = 0
        self.last_heartbeat_wall = -math.inf

    # ---- starting -----------------------------------------------------------------------
    def begin(self, has_peer: bool) -> None:
        """The clock starts (before the vehicle's first messages go out). Lockstep with nobody
        to answer yet: real time until a setpoint comes."""
        self.started = True
        if self.lockstep and not has_peer:
            self.free_run = True

    def running(self, now: float, t_us: int) -> None:
        """The vehicle's first messages are out: wait for the answer, anchor real time."""
        if self.lockstep and self.unanswered and not self.free_run:
            self.wait_for_answer(now)
        self.anchor_wall, self.anchor_us = now, t_us

    # ---- lockstep frames and answers ----------------------------------------------------
    def frame_sent(self, time_boot_ms: int) -> None:
        """A telemetry frame (its time_boot_ms) went on the wire: it wants an answer."""
        self.unanswered = True
        self.frames.append(time_boot_ms)

    def is_stale(self, time_boot_ms: int) -> bool:
        """Lockstep: does an answer's time_boot_ms name a frame older than the latest?"""
        if not self.lockstep or not self.frames or time_boot_ms == 0:
            return False  # 0: the sender does not say which frame it answers
        return time_boot_ms != self.frames[-1] and time_boot_ms in self.frames

    def answered(self, time_boot_ms: int, t_us: int = 0) -> None:
        """A valid setpoint arrived (the vehicle at t_us): in lockstep (unless stale) it
        releases the clock."""
        if not self.lockstep or self.is_stale(time_boot_ms):
            return
        self.unanswered = False
        self.waiting = False
        self.free_run = False
        self.paused = False
        self.last_answer_us = t_us

    def gone(self, t_us: int) -> bool:
        """Lockstep: a controller answered once, and not for pause_after_us since."""
        return (
            self.lockstep
            and self.pause_after_us is not None
            and self.last_answer_us is not None
            and t_us - self.last_answer_us >= self.pause_after_us
        )

    def resume(self, t_us: int) -> None:
        """A packet from a peer while paused (the vehicle at t_us): lockstep again from the
        next frame (it waits for that frame's answer, or answer_timeout_s, as at the start);
        paused again after pause_after_us without an answer."""
        if not self.paused:
            return
        self.paused = False
        self.free_run = False
        self.waiting = False
        self.last_answer_us = t_us

    def wait_for_answer(self, now: float) -> None:
        self.waiting = True
        self.wait_deadline = now + self.answer_timeout_s

    def must_wait(self, boundary: bool) -> bool:
        """After a tick that reached a frame boundary or not: stop for the answer?"""
        return not self.free_run and boundary and self.unanswered

    # ---- pacing -------------------------------------------------------------------------
    def target_us(self, now: float) -> int:
        """Real time: the simulated time the wall clock asks for now."""
        return self.anchor_us + int((now - self.anchor_wall) * 1e6)

    def plan(self, now: float, t_us: int, tick_us: int) -> Plan:
        """What to do at wall time now, the vehicle at t_us with steps of tick_us."""
        if not self.started:
            return Plan(start=now - self.wall0 >= self.start_timeout_s)
        if self.paused:
            return Plan()
        if self.gone(t_us):
            self.paused = True
            self.waiting = False
            return Plan(paused=True)
        if self.free_run:
            n = (self.target_us(now) - t_us) // tick_us
            return Plan(ticks=min(max(n, 0), MAX_TICKS_PER_CALL), realtime=True)
        if self.waiting:
            if now < self.wait_deadline:
                return Plan()
            self.waiting = False
            self.free_run = True
            self.anchor_wall, self.anchor_us = now, t_us
            return Plan(fell_back=True)
        return Plan(ticks=MAX_TICKS_PER_CALL)

    def settle(self, now: float, t_us: int) -> None:
        """After a real-time catch-up to t_us: slip if still too far behind the wall clock."""
        if self.target_us(now) - t_us > REALTIME_SLIP_S * 1e6:
            self.anchor_wall, self.anchor_us = now, t_us

    def wait_s(self, now: float, t_us: int, tick_us: int, next_event_us: int) -> float:
        """How long the loop may sleep (packets wake it earlier); next_event_us: when the
        next message or delayed packet is due on the simulated clock."""
        if not self.started or self.paused:
            return MAX_WAIT_S
        if self.free_run:
            event_us = max(next_event_us, t_us + tick_us)
            due = self.anchor_wall + (event_us - self.anchor_us) / 1e6
            return min(MAX_WAIT_S, max(0.0, due - now))
        if self.waiting:
            return min(MAX_WAIT_S, max(0.0, self.wait_deadline - now))
        return 0.0

    # ---- wall-clock heartbeat -----------------------------------------------------------
    def heartbeat_sent(self, now: float) -> None:
        self.last_heartbeat_wall = now

    def heartbeat_due(self, now: float) -> bool:
        """Lockstep: a HEARTBEAT is owed on the wall clock (discovery, link keep-alive): every
        DISCOVERY_HEARTBEAT_PERIOD_S until the clock starts, then every HEARTBEAT_WALL_PERIOD_S."""
        period = HEARTBEAT_WALL_PERIOD_S if self.started else DISCOVERY_HEARTBEAT_PERIOD_S
        return self.lockstep and now - self.last_heartbeat_wall >= period
