"""The COMMAND_LONG queue: one request in flight at a time, ACK waiting and retries; no I/O.

``poll(now)`` says what to do next: send a request (``Send``) or report one that gave up
(``Completed`` with result None); ``ack(command, result, now)`` reports one the vehicle answered.
A request is sent again after ack_timeout_s without an ACK, an IN_PROGRESS ACK extends the wait
to in_progress_timeout_s, TEMPORARILY_REJECTED is retried, and after ack_attempts sends it gives
up. Which request completed and how is data (``Completed.step``, ``.result``), not a callback.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.link.convert import CommandLong
from offboard.link.events import Step


@dataclass(frozen=True)
class Send:
    """Send ``request`` now; ``attempt`` counts from 1 (its confirmation field is attempt - 1)."""

    step: Step
    request: CommandLong
    attempt: int

    @property
    def confirmation(self) -> int:
        return self.attempt - 1


@dataclass(frozen=True)
class Completed:
    """The vehicle answered ``request`` with ``result`` (a MAV_RESULT); None: it never did."""

    step: Step
    request: CommandLong
    result: int | None


@dataclass
class _InFlight:
    step: Step
    request: CommandLong
    attempts: int = 0
    deadline: float = 0.0


class RequestQueue:
    """COMMAND_LONGs sent one after the other, each until ACKed or given up (seconds: ``now``)."""

    def __init__(
        self, ack_timeout_s: float, ack_attempts: int, in_progress_timeout_s: float
    ) -> None:
        self.ack_timeout_s = ack_timeout_s
        self.ack_attempts = ack_attempts
        self.in_progress_timeout_s = in_progress_timeout_s
        self._current: _InFlight | None = None
        self._queue: deque[_InFlight] = deque()

    @property
    def idle(self) -> bool:
        """Nothing in flight and nothing waiting."""
        return self._current is None and not self._queue

    def add(self, step: Step, request: CommandLong) -> None:
        self._queue.append(_InFlight(step, request))

    def clear(self) -> None:
        """Forget every request (no completion is reported for them)."""
        self._current = None
        self._queue.clear()

    def poll(self, now: float) -> Send | Completed | None:
        """At most one action per call: the next (re)send, or a request that gave up."""
        p = self._current
        if p is None:
            if not self._queue:
                return None
            p = self._current = self._queue.popleft()
        if p.attempts and now < p.deadline:
            return None
        if p.attempts >= self.ack_attempts:
            self._current = None
            return Completed(p.step, p.request, None)
        p.attempts += 1
        p.deadline = now + self.ack_timeout_s
        return Send(p.step, p.request, p.attempts)

    def expects(self, command: int) -> bool:
        """Whether an ACK for ``command`` (MAV_CMD) answers the request in flight."""
        return self._current is not None and self._current.request.command == command

    def ack(self, command: int, result: int, now: float) -> Completed | None:
        """An ACK arrived; the completed request, or None (not ours, or still waiting)."""
        p = self._current
        if p is None or p.request.command != command:
            return None
        if result == mavlink.MAV_RESULT_IN_PROGRESS:
            p.deadline = now + self.in_progress_timeout_s
            return None
        if result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and p.attempts < self.ack_attempts:
            p.deadline = now + self.ack_timeout_s
            return None
        self._current = None
        return Completed(p.step, p.request, result)
