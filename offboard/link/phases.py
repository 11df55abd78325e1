"""The session's phases, what moves it between them, and how long it may stay in each.

Modelled on h11's ``_state.py``: the transitions are data, a table keyed by (phase, trigger)
whose value is the set of phases the session may go to; ``next_phase`` checks a move against it.
No I/O and no clock: the session (``offboard.link.session``) feeds triggers in and keeps time.

Two phase changes have more than one allowed target: LEAVING on the heartbeat showing the vehicle
out of offboard goes to LANDING with ``--land``, else DONE; a refusal or deadline while leaving
or landing ends in FAILED, or in DONE when the user interrupted (exit 130, not 4).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Phase(StrEnum):
    CONNECTING = "connecting"
    STREAMING = "streaming"
    PREARM = "pre-arm"  # ArduPilot: streaming, waiting for its pre-arm checks and a position
    OFFBOARD = "offboard"
    ARMING = "arming"
    ACTIVE = "active"
    LEAVING = "leaving"  # asked for hold/land after a normal end; level hover until it switches
    LANDING = "landing"  # --land: waiting to be on the ground, then disarm
    STOPPING = "stopping"  # failsafe: no more setpoints; asking for hold/land once
    DONE = "done"
    FAILED = "failed"


TERMINAL = frozenset({Phase.DONE, Phase.FAILED})


class Trigger(StrEnum):
    """What can move the session from one phase to another."""

    HEARTBEAT = "autopilot heartbeat"  # the first one: the vehicle is known
    UNFIT = "vehicle unfit"  # unknown autopilot, or already armed in offboard
    READY = "stream ready"  # setpoint_lead_s of setpoints, fresh telemetry, no request pending
    SHOWS_OFFBOARD = "heartbeat shows offboard"
    SHOWS_ARMED = "heartbeat shows armed"
    LEFT_OFFBOARD = "heartbeat shows offboard left"
    DISARMED = "heartbeat shows disarmed"
    LANDED = "landed and disarmed"
    ACK_ACCEPTED = "ACK accepted"
    ACK_REFUSED = "ACK refused"
    NO_ANSWER = "no ACK after every attempt"
    TELEMETRY_STALE = "telemetry stale"
    BAD_SIGNATURES = "only badly signed packets"
    DEADLINE = "deadline passed"
    SILENT = "vehicle silent"  # no packet at all from the vehicle for silent_timeout_s
    ALREADY_SAFE = "vehicle already holding, landing or disarmed"
    THRUST_IS_CLIMB_RATE = "ArduPilot GUID_OPTIONS bit 3 clear"  # read back before arming
    STOP = "stop asked"
    WAIT_PREARM = "pre-arm checks pending"
    PREARM_OK = "pre-arm checks passed and position flowing"


_REFUSED = frozenset({Phase.FAILED})
_REFUSED_OR_INTERRUPTED = frozenset({Phase.FAILED, Phase.DONE})


def _to(*phases: Phase) -> frozenset[Phase]:
    return frozenset(phases)


TRANSITIONS: dict[tuple[Phase, Trigger], frozenset[Phase]] = {
    (Phase.CONNECTING, Trigger.HEARTBEAT): _to(Phase.STREAMING),
    (Phase.CONNECTING, Trigger.BAD_SIGNATURES): _REFUSED,
    (Phase.CONNECTING, Trigger.DEADLINE): _REFUSED,
    (Phase.CONNECTING, Trigger.STOP): _to(Phase.DONE),
    # A silent vehicle ends every phase after connecting (issue 12): refused before control,
    # the failsafe while flying, failed (or interrupted) on the way out.
    (Phase.STREAMING, Trigger.SILENT): _REFUSED,
    (Phase.PREARM, Trigger.SILENT): _REFUSED,
    (Phase.OFFBOARD, Trigger.SILENT): _REFUSED,
    (Phase.ARMING, Trigger.SILENT): _REFUSED,
    (Phase.ACTIVE, Trigger.SILENT): _to(Phase.STOPPING),
    (Phase.LEAVING, Trigger.SILENT): _REFUSED_OR_INTERRUPTED,
    (Phase.LANDING, Trigger.SILENT): _REFUSED_OR_INTERRUPTED,
    (Phase.STOPPING, Trigger.SILENT): _REFUSED,
    (Phase.STREAMING, Trigger.UNFIT): _REFUSED,
    (Phase.STREAMING, Trigger.NO_ANSWER): _REFUSED,  # a message interval, the vehicle signs
    (Phase.STREAMING, Trigger.DEADLINE): _REFUSED,
    (Phase.STREAMING, Trigger.TELEMETRY_STALE): _REFUSED,
    (Phase.STREAMING, Trigger.READY): _to(Phase.OFFBOARD),
    (Phase.STREAMING, Trigger.THRUST_IS_CLIMB_RATE): _REFUSED,
    (Phase.OFFBOARD, Trigger.THRUST_IS_CLIMB_RATE): _REFUSED,
    (Phase.ARMING, Trigger.THRUST_IS_CLIMB_RATE): _REFUSED,
    (Phase.PREARM, Trigger.THRUST_IS_CLIMB_RATE): _REFUSED,
    (Phase.STREAMING, Trigger.STOP): _to(Phase.LEAVING, Phase.DONE),
    (Phase.STREAMING, Trigger.WAIT_PREARM): _to(Phase.PREARM),
    (Phase.PREARM, Trigger.PREARM_OK): _to(Phase.STREAMING),
    (Phase.PREARM, Trigger.DEADLINE): _REFUSED,
    (Phase.PREARM, Trigger.NO_ANSWER): _REFUSED,  # a message interval, the vehicle signs
    (Phase.PREARM, Trigger.STOP): _to(Phase.LEAVING, Phase.DONE),
    (Phase.OFFBOARD, Trigger.SHOWS_OFFBOARD): _to(Phase.ARMING),
    (Phase.OFFBOARD, Trigger.ACK_REFUSED): _REFUSED,
    (Phase.OFFBOARD, Trigger.NO_ANSWER): _REFUSED,
    (Phase.OFFBOARD, Trigger.DEADLINE): _REFUSED,
    (Phase.OFFBOARD, Trigger.TELEMETRY_STALE): _REFUSED,
    (Phase.OFFBOARD, Trigger.STOP): _to(Phase.LEAVING, Phase.DONE),
    (Phase.ARMING, Trigger.SHOWS_ARMED): _to(Phase.ACTIVE),
    (Phase.ARMING, Trigger.LEFT_OFFBOARD): _REFUSED,
    (Phase.ARMING, Trigger.ACK_REFUSED): _REFUSED,
    (Phase.ARMING, Trigger.NO_ANSWER): _REFUSED,
    (Phase.ARMING, Trigger.DEADLINE): _REFUSED,
    (Phase.ARMING, Trigger.TELEMETRY_STALE): _REFUSED,
    (Phase.ARMING, Trigger.STOP): _to(Phase.LEAVING),
    (Phase.ACTIVE, Trigger.DISARMED): _to(Phase.STOPPING),
    (Phase.ACTIVE, Trigger.LEFT_OFFBOARD): _to(Phase.STOPPING),
    (Phase.ACTIVE, Trigger.TELEMETRY_STALE): _to(Phase.STOPPING),
    (Phase.ACTIVE, Trigger.STOP): _to(Phase.LEAVING),
    (Phase.LEAVING, Trigger.LEFT_OFFBOARD): _to(Phase.LANDING, Phase.DONE),
    (Phase.LEAVING, Trigger.ACK_REFUSED): _REFUSED_OR_INTERRUPTED,
    (Phase.LEAVING, Trigger.NO_ANSWER): _REFUSED_OR_INTERRUPTED,
    (Phase.LEAVING, Trigger.DEADLINE): _REFUSED_OR_INTERRUPTED,
    (Phase.LANDING, Trigger.LANDED): _to(Phase.DONE),
    (Phase.LANDING, Trigger.ACK_REFUSED): _REFUSED_OR_INTERRUPTED,  # the disarm
    (Phase.LANDING, Trigger.NO_ANSWER): _REFUSED_OR_INTERRUPTED,
    (Phase.LANDING, Trigger.DEADLINE): _REFUSED_OR_INTERRUPTED,
    (Phase.STOPPING, Trigger.ALREADY_SAFE): _REFUSED,
    (Phase.STOPPING, Trigger.ACK_ACCEPTED): _REFUSED,
    (Phase.STOPPING, Trigger.ACK_REFUSED): _REFUSED,
    (Phase.STOPPING, Trigger.NO_ANSWER): _REFUSED,
    (Phase.STOPPING, Trigger.DEADLINE): _REFUSED,
}


class TransitionError(RuntimeError):
    """A phase change the table does not allow (a bug in the session, never the vehicle's)."""


def next_phase(phase: Phase, trigger: Trigger, target: Phase) -> Phase:
    """``target`` if the table allows (phase, trigger) -> target; TransitionError if not."""
    allowed = TRANSITIONS.get((phase, trigger))
    if allowed is None or target not in allowed:
        raise TransitionError(f"{phase.value} --{trigger.value}--> {target.value} is not allowed")
    return target


class Since(StrEnum):
    """What a deadline is measured from."""

    PHASE_START = "phase start"
    PHASE_START_NO_SAMPLE = "phase start, while no LOCAL_POSITION_NED has come"
    LAST_SAMPLE = "the last new LOCAL_POSITION_NED"
    LAST_PACKET = "the last packet of any kind from the vehicle"
    FIRST_BAD_SIGNATURE = "the first badly signed packet, while none verified"
    ACK_ACCEPTED = "the ACK that accepted the step's request"


@dataclass(frozen=True)
class Deadline:
    """A bound on a phase: ``setting`` (a SessionSettings field, seconds) after ``since``.

    When it passes, ``trigger`` is fed to the table. It is not armed while ``since`` has not
    happened (no bad signature yet, no ACK yet, no sample yet).
    """

    setting: str
    since: Since
    trigger: Trigger
    inclusive: bool = False  # passed at elapsed >= limit (else elapsed > limit)

    def passed(self, since_s: float, limit_s: float, now: float) -> bool:
        if self.since is Since.ACK_ACCEPTED:
            return now > since_s + limit_s  # a moment fixed when the ACK came
        elapsed = now - since_s
        return elapsed >= limit_s if self.inclusive else elapsed > limit_s


_CONFIRM = Deadline("confirm_timeout_s", Since.ACK_ACCEPTED, Trigger.DEADLINE)
_STALE_ABORT = Deadline("stale_abort_s", Since.LAST_SAMPLE, Trigger.TELEMETRY_STALE)
# Silence (no packet of any kind from the vehicle) is its own trigger, separate from a slow
# landing or a pre-arm wait: every phase after connecting ends within silent_timeout_s of the
# vehicle's last packet (issue 12; LANDING waited land_timeout_s = 60 s, PREARM 120 s).
_SILENT = Deadline("silent_timeout_s", Since.LAST_PACKET, Trigger.SILENT)

# Per phase, checked in this order. STREAMING after its first sample and STOPPING had no bound
# before issue 15: STREAMING now gives up when telemetry is older than telemetry_timeout_s, and
# STOPPING after stop_timeout_s (its request alone ends it within ack_attempts * ack_timeout_s
# unless the vehicle keeps answering IN_PROGRESS). CONNECTING is bounded by connect_timeout_s
# alone: the vehicle has not spoken yet, and its first heartbeat moves the session on.
DEADLINES: dict[Phase, tuple[Deadline, ...]] = {
    Phase.CONNECTING: (
        Deadline(
            "bad_signature_fail_s",
            Since.FIRST_BAD_SIGNATURE,
            Trigger.BAD_SIGNATURES,
            inclusive=True,
        ),
        Deadline("connect_timeout_s", Since.PHASE_START, Trigger.DEADLINE),
    ),
    Phase.STREAMING: (
        _SILENT,
        Deadline("telemetry_timeout_s", Since.PHASE_START_NO_SAMPLE, Trigger.DEADLINE),
        Deadline("telemetry_timeout_s", Since.LAST_SAMPLE, Trigger.TELEMETRY_STALE),
    ),
    Phase.PREARM: (_SILENT, Deadline("prearm_timeout_s", Since.PHASE_START, Trigger.DEADLINE)),
    Phase.OFFBOARD: (_SILENT, _CONFIRM, _STALE_ABORT),
    Phase.ARMING: (_SILENT, _CONFIRM, _STALE_ABORT),
    Phase.ACTIVE: (_STALE_ABORT, _SILENT),
    Phase.LEAVING: (_SILENT, Deadline("leave_timeout_s", Since.PHASE_START, Trigger.DEADLINE)),
    Phase.LANDING: (_SILENT, Deadline("land_timeout_s", Since.PHASE_START, Trigger.DEADLINE)),
    Phase.STOPPING: (_SILENT, Deadline("stop_timeout_s", Since.PHASE_START, Trigger.DEADLINE)),
    Phase.DONE: (),
    Phase.FAILED: (),
}
