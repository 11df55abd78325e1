"""What the session tells its user, as data: ``offboard.flight.outcome`` words each event.

Every event is a frozen dataclass; the vehicle's state in it is a snapshot taken when the event
happened (``VehicleView``), so rendering later says what was true then.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from offboard.link.phases import Phase, Trigger


class Outcome(StrEnum):
    """How a session ended (``offboard.flight.outcome`` maps it to the process exit code)."""

    OK = "ok"
    NO_VEHICLE = "no vehicle"
    REFUSED = "refused"
    FAILSAFE = "failsafe"
    INTERRUPTED = "interrupted"


class Step(StrEnum):
    """What the session was doing: a handshake step, or the request it had sent."""

    CONNECT = "connect"
    MESSAGE_INTERVAL = "message interval"
    STREAM = "stream"  # setpoints before the mode switch, waiting for telemetry
    OFFBOARD = "offboard"
    ARM = "arm"
    LEAVE = "leave"
    LAND = "land"
    DISARM = "disarm"
    FAILSAFE_EXIT = "failsafe exit"  # the hold/land request after a failsafe


class Why(StrEnum):
    """Why the session gave up (exit 3 for NO_HEARTBEAT, else 4)."""

    NO_HEARTBEAT = "no heartbeat"
    SIGNATURES_DIFFER = "signatures differ"
    SIGNING_CLOCK_BEHIND = "signing clock behind"  # our key, timestamps over a minute old
    UNSIGNED_REJECTED = "unsigned rejected"
    UNKNOWN_AUTOPILOT = "unknown autopilot"
    ALREADY_ARMED = "already armed"
    NO_ANSWER = "no answer"
    REJECTED = "rejected"
    NO_POSITION = "no position"
    NOT_CONFIRMED = "not confirmed"
    TELEMETRY_LOST = "telemetry lost"
    LEFT_OFFBOARD = "left offboard"
    STAYED = "stayed"
    NOT_LANDED = "not landed"
    GUID_OPTIONS = "GUID_OPTIONS bit 3 clear"  # ArduPilot would read our thrust as climb rate
    PREARM = "pre-arm checks"  # ArduPilot's never passed (or no position came) in time
    SILENT = "vehicle silent"  # no packet at all from it for silent_timeout_s


class Cause(StrEnum):
    """What set a failsafe off while the controller was flying."""

    TELEMETRY_LOST = "telemetry lost"
    DISARMED = "disarmed"
    LEFT_OFFBOARD = "left offboard"


@dataclass(frozen=True)
class VehicleView:
    """The vehicle as the session saw it when an event happened."""

    autopilot_name: str
    system_id: int
    kind: str | None  # convert.PX4, convert.ARDUPILOT or None
    mode: str
    armed: bool
    offboard: bool

    @classmethod
    def of(cls, v: Any) -> VehicleView:
        """Snapshot of a telemetry.VehicleState."""
        return cls(v.autopilot_name, v.system_id, v.kind, v.mode, v.armed, v.offboard)


@dataclass(frozen=True)
class PhaseChanged:
    old: Phase
    new: Phase
    trigger: Trigger
    vehicle: VehicleView | None = None
    land: bool = False  # the session ends by landing (--land), not holding


@dataclass(frozen=True)
class Streaming:
    """Setpoints stream at the hover thrust (normalized 0..1) before the mode switch."""

    hover_thrust: float


@dataclass(frozen=True)
class ExitRequested:
    """After a failsafe: asking for land (or hold)."""

    land: bool


@dataclass(frozen=True)
class Refused:
    """The session gave up; the fields a ``why`` does not use keep their defaults."""

    why: Why
    step: Step
    phase: Phase  # the phase it gave up in
    label: str = ""  # the request concerned, in words ("switch to OFFBOARD")
    result: int | None = None  # its MAV_RESULT; None: no answer
    attempts: int = 0  # sent this many times
    mode: str = ""  # the vehicle's mode then
    kind: str | None = None
    autopilot: int = 0  # MAV_AUTOPILOT of an unknown autopilot
    limit_s: float = 0.0  # the setting that ran out
    age_s: float = 0.0  # of the newest telemetry
    packets: int = 0  # badly signed or unsigned packets counted
    unkeyed: bool = False  # the vehicle signs its packets and we have no key
    vehicle_said: str | None = None  # its last STATUSTEXT
    value: int = 0  # GUID_OPTIONS as read back


@dataclass(frozen=True)
class Failsafe:
    """Commanding stopped at once; the session asks for hold (or land) and exits 5."""

    cause: Cause
    mode: str = ""
    kind: str | None = None
    age_s: float = 0.0  # of the newest telemetry


@dataclass(frozen=True)
class Finished:
    outcome: Outcome
    refused: Refused | None = None
    failsafe: Failsafe | None = None


@dataclass(frozen=True)
class Retrying:
    """No ACK to ``label`` in ack_timeout_s: sent again, this is try ``attempt`` (2, 3, ...)."""

    label: str
    attempt: int


@dataclass(frozen=True)
class IntervalNotAccepted:
    """A SET_MESSAGE_INTERVAL refused or unanswered (result None): the default rate it is."""

    label: str
    result: int | None


@dataclass(frozen=True)
class ThrustIsClimbRate:
    """ArduPilot: GUIDED_NOGPS reads thrust as a climb rate unless GUID_OPTIONS bit 3 is set."""


@dataclass(frozen=True)
class GuidOptions:
    """ArduPilot's GUID_OPTIONS parameter as read back."""

    value: int


@dataclass(frozen=True)
class AngleBoost:
    """ArduPilot's ATC_ANGLE_BOOST as read back: when enabled, its attitude controller divides
    the thrust we send by cos(roll) cos(pitch), a second tilt compensation on top of ours."""

    value: int


@dataclass(frozen=True)
class HoverParam:
    """The autopilot's own hover thrust estimate as read back (PX4 MPC_THR_HOVER, ArduPilot
    MOT_THST_HOVER), normalized 0..1: a prior, not the truth (ArduCopter's stays 0.39 in
    GUIDED_NOGPS while 0.37 holds)."""

    name: str
    value: float


@dataclass(frozen=True)
class WaitingPrearm:
    """ArduPilot: its pre-arm checks have not passed yet (SYS_STATUS health bit); we keep the
    setpoint stream and wait before switching mode. waited_s: wall seconds so far."""

    waited_s: float
    vehicle_said: str | None = None
    prearm_ok: bool = False  # the SYS_STATUS pre-arm bit is set
    position: bool = False  # a LOCAL_POSITION_NED has come


@dataclass(frozen=True)
class PrearmPassed:
    waited_s: float


@dataclass(frozen=True)
class TelemetryLate:
    age_s: float


@dataclass(frozen=True)
class TelemetryBack:
    pass


@dataclass(frozen=True)
class ClockJumped:
    """The vehicle's clock jumped (``kind``: forward, back or reboot) from ``from_ms`` to
    ``to_ms`` time_boot_ms, confirmed by a second sample: the session re-synchronised on the new
    timeline (flight time goes on from where it was). ``count``: jumps so far."""

    kind: str
    from_ms: int
    to_ms: int
    count: int


@dataclass(frozen=True)
class StampIgnored:
    """A LOCAL_POSITION_NED stamped ``t_ms`` while the last sample was at ``last_ms``: beyond the
    jump bounds, not used (a spoofed stamp, or the first of a jump). ``count``: so far; told at
    1, 10, 100, ... so a flood of them is not a flood of lines."""

    t_ms: int
    last_ms: int
    count: int


@dataclass(frozen=True)
class VehicleText:
    """A STATUSTEXT from the vehicle."""

    text: str


@dataclass(frozen=True)
class ControllerFailed:
    """The controller raised; a hover went out instead. ``error``: type name and message."""

    error_type: str
    message: str


Event = (
    PhaseChanged
    | Streaming
    | ExitRequested
    | Refused
    | Failsafe
    | Finished
    | Retrying
    | IntervalNotAccepted
    | ThrustIsClimbRate
    | GuidOptions
    | HoverParam
    | AngleBoost
    | WaitingPrearm
    | PrearmPassed
    | TelemetryLate
    | TelemetryBack
    | VehicleText
    | ControllerFailed
    | ClockJumped
    | StampIgnored
)
