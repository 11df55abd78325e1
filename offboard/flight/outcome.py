"""The words and exit codes of a flight: every session event as the line the user sees.

``render(event) -> Line | None`` (None: nothing to say); ``exit_code(outcome)`` is the process
exit code; ``reason_text`` / ``failsafe_text`` are the summary's "reason" and "failsafe".
CLI advice (which flag to pass) lives here too: the session only says what it saw.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from offboard.link import convert
from offboard.link.events import (
    AngleBoost,
    Cause,
    ClockJumped,
    ControllerFailed,
    Event,
    ExitRequested,
    Failsafe,
    Finished,
    GuidOptions,
    HoverParam,
    IntervalNotAccepted,
    Outcome,
    PhaseChanged,
    PrearmPassed,
    Refused,
    Retrying,
    StampIgnored,
    Step,
    Streaming,
    TelemetryBack,
    TelemetryLate,
    ThrustIsClimbRate,
    VehicleText,
    WaitingPrearm,
    Why,
)
from offboard.link.phases import Phase, Trigger

EXIT_OK = 0
EXIT_NO_VEHICLE = 3
EXIT_REFUSED = 4
EXIT_FAILSAFE = 5
EXIT_INTERRUPTED = 130

EXIT_CODES: dict[Outcome, int] = {
    Outcome.OK: EXIT_OK,
    Outcome.NO_VEHICLE: EXIT_NO_VEHICLE,
    Outcome.REFUSED: EXIT_REFUSED,
    Outcome.FAILSAFE: EXIT_FAILSAFE,
    Outcome.INTERRUPTED: EXIT_INTERRUPTED,
}


def exit_code(outcome: Outcome | None) -> int | None:
    """The process exit code of a finished session; None while it is not finished."""
    return None if outcome is None else EXIT_CODES[outcome]


class Level(StrEnum):
    PHASE = "phase"  # stdout
    WARNING = "warning"  # stderr
    ERROR = "error"  # stderr, always
    INFO = "info"  # stdout with --verbose


@dataclass(frozen=True)
class Line:
    level: Level
    text: str


# --- refusals and failsafes -------------------------------------------------------------------

SIGNING_ADVICE = (
    "; the vehicle signs its packets and we have no key, so it ignores us: pass "
    "--signing-key or --signing-passphrase"
)
_REJECTED_HINTS = {
    Step.ARM: (
        "check the pre-arm checks (the vehicle must be landed, healthy "
        "and in a mode that allows arming)"
    ),
    Step.DISARM: "disarm it by hand",
}


def _signing(r: Refused) -> str:
    return SIGNING_ADVICE if r.unkeyed else ""


def _rejected_hint(r: Refused) -> str:
    if r.step == Step.OFFBOARD:
        if r.kind == convert.ARDUPILOT:
            return (
                "check that the copter is ready for GUIDED_NOGPS (pre-arm checks, EKF) and "
                "that SET_ATTITUDE_TARGET reaches it"
            )
        return (
            "PX4 needs a steady SET_ATTITUDE_TARGET stream before OFFBOARD and a valid local "
            "position; check the link rate and COM_RC_IN_MODE / the position estimate"
        )
    if r.step == Step.LEAVE:
        return f"it stays in {r.mode}; stopped streaming, its offboard-loss failsafe takes over"
    return _REJECTED_HINTS.get(r.step, "")


def refusal_text(r: Refused) -> str:
    """Why the session gave up, in plain words."""
    w = r.why
    if w == Why.NO_ANSWER or w == Why.REJECTED:
        tail = f"; the vehicle last said: '{r.vehicle_said}'" if r.vehicle_said else ""
        if r.result is None:
            return (
                f"the vehicle did not answer '{r.label}' after {r.attempts} tries: "
                "check the link (and signing)" + _signing(r) + tail
            )
        name = convert.MAV_RESULT_NAMES.get(r.result, str(r.result))
        return f"the vehicle refused to {r.label} ({name}): {_rejected_hint(r)}{tail}"
    if w == Why.NO_HEARTBEAT:
        return (
            f"no heartbeat from an autopilot within {r.limit_s:g} s: is "
            "the vehicle running, and sending to this address and port?"
        )
    if w == Why.SIGNATURES_DIFFER:
        return (
            f"refused: {r.packets} packets from the vehicle carry a signature that "
            "does not match our key: the signing keys differ (check --signing-key / "
            "--signing-passphrase against the vehicle's)"
        )
    if w == Why.SIGNING_CLOCK_BEHIND:
        return (
            f"refused: {r.packets} packets from the vehicle carry our key's signature but a "
            "timestamp more than a minute behind our clock: the vehicle's signing clock is "
            "behind (set its clock, or restart its signing stream)"
        )
    if w == Why.UNSIGNED_REJECTED:
        return (
            f"refused: {r.packets} unsigned packets from the vehicle were rejected "
            "because a signing key was given; the vehicle does not sign (set up signing on "
            "the vehicle or fly without a key)"
        )
    if w == Why.UNKNOWN_AUTOPILOT:
        return (
            f"the autopilot is neither PX4 nor ArduPilot (MAV_AUTOPILOT {r.autopilot}): "
            "its modes are unknown, refusing to fly it"
        )
    if w == Why.ALREADY_ARMED:
        return (
            f"the vehicle is already armed in {r.mode}: another program may be flying "
            "it; refusing to take over (switch it to a hold mode first)"
        )
    if w == Why.PREARM:
        said = f"; the vehicle last said: '{r.vehicle_said}'" if r.vehicle_said else ""
        if r.label == "position":
            return (
                f"ArduPilot's pre-arm checks passed but no LOCAL_POSITION_NED came within "
                f"{r.limit_s:g} s: its EKF needs an origin (GPS, or set one)" + said
            )
        return (
            f"ArduPilot's pre-arm checks did not pass within {r.limit_s:g} s (SYS_STATUS "
            "pre-arm bit)" + said
        )
    if w == Why.NO_POSITION:
        return (
            f"no LOCAL_POSITION_NED from the vehicle in "
            f"{r.limit_s:g} s: it needs a local position "
            "estimate (PX4: EKF2 with a position source; ArduPilot: EKF origin "
            "set)" + _signing(r)
        )
    if w == Why.NOT_CONFIRMED:
        what = f"mode {r.mode}" if r.phase == Phase.OFFBOARD else "disarmed"
        return (
            f"the vehicle accepted '{r.label}' but its heartbeat still "
            f"reports {what} after {r.limit_s:g} s"
        )
    if w == Why.TELEMETRY_LOST:
        return (
            f"telemetry lost during the {r.phase.value} step "
            f"(no LOCAL_POSITION_NED for {r.age_s:.1f} s)"
        )
    if w == Why.LEFT_OFFBOARD:
        return (
            f"the vehicle left {convert.offboard_label(r.kind)} before it was armed (now {r.mode})"
        )
    if w == Why.GUID_OPTIONS:
        return (
            f"ArduPilot's GUID_OPTIONS is {r.value}: bit 3 (value 8) is not set, so it would "
            "read our thrust as a climb rate (0.5 = hold); set GUID_OPTIONS to include 8 "
            f"(e.g. param set GUID_OPTIONS {r.value | 8}) and fly again"
        )
    if w == Why.SILENT:
        return (
            f"the vehicle went silent during the {r.phase.value} step: no packet from it for "
            f"{r.age_s:.1f} s (limit {r.limit_s:g} s; vehicle gone or link down)"
        )
    if w == Why.STAYED:
        return (
            f"the vehicle stayed in {r.mode} {r.limit_s:g} s after "
            "being asked to leave; stopped streaming, its offboard-loss failsafe "
            "takes over"
        )
    return f"not landed {r.limit_s:g} s after the land request"


def failsafe_text(f: Failsafe | None) -> str | None:
    """What set the failsafe off, in plain words (None: no failsafe)."""
    if f is None:
        return None
    if f.cause == Cause.TELEMETRY_LOST:
        return (
            f"telemetry lost: no LOCAL_POSITION_NED for {f.age_s:.1f} s (vehicle gone or link down)"
        )
    if f.cause == Cause.DISARMED:
        return f"the vehicle disarmed in flight (mode {f.mode})"
    return (
        f"the vehicle left {convert.offboard_label(f.kind)} (now {f.mode}): a pilot or "
        "another program took over; not fighting it"
    )


def reason_text(session: Any) -> str | None:
    """The summary's reason: why the session gave up or failed safe (None: it did neither)."""
    if session.refused is not None:
        return refusal_text(session.refused)
    return failsafe_text(session.failsafe)


# --- every event --------------------------------------------------------------------------------


def _exit_word(land: bool) -> str:
    return "land" if land else "hold"


def _phase_line(e: PhaseChanged) -> str | None:
    v = e.vehicle
    new = e.new
    if v is None:
        return None
    if new == Phase.STREAMING and e.trigger == Trigger.PREARM_OK:
        return None  # PrearmPassed says it
    if new == Phase.PREARM:
        return "waiting for ArduPilot's pre-arm checks and its local position (streaming hover)"
    if new == Phase.STREAMING:
        arm = "armed" if v.armed else "disarmed"
        return f"connected: {v.autopilot_name} system {v.system_id}, mode {v.mode}, {arm}"
    if new == Phase.OFFBOARD:
        return f"offboard: already in {convert.offboard_label(v.kind)}" if v.offboard else None
    if new == Phase.ARMING:
        return f"offboard: vehicle in {v.mode}"
    if new == Phase.ACTIVE:
        return "armed: the controller is flying"
    if new == Phase.LEAVING:
        return f"leaving {convert.offboard_label(v.kind)}: asking for {_exit_word(e.land)}"
    if new == Phase.LANDING:
        return f"landing ({v.mode})"
    if new == Phase.DONE and e.trigger == Trigger.LEFT_OFFBOARD:
        return f"holding ({v.mode})"
    if new == Phase.DONE and e.trigger == Trigger.LANDED:
        return "landed and disarmed"
    return None


def _finished_line(e: Finished) -> Line | None:
    if e.outcome in (Outcome.OK, Outcome.INTERRUPTED):
        return None
    text = refusal_text(e.refused) if e.refused is not None else failsafe_text(e.failsafe)
    return Line(Level.ERROR, text) if text else None


def render(event: Event) -> Line | None:
    """The line the user sees for one session event; None: nothing to say."""
    if isinstance(event, PhaseChanged):
        text = _phase_line(event)
        return Line(Level.PHASE, text) if text else None
    if isinstance(event, Finished):
        return _finished_line(event)
    if isinstance(event, Failsafe):
        return Line(Level.ERROR, f"failsafe: {failsafe_text(event)}")
    if isinstance(event, Streaming):
        return Line(Level.PHASE, f"streaming setpoints (hover thrust {event.hover_thrust:.3f})")
    if isinstance(event, ExitRequested):
        return Line(Level.PHASE, f"asking for {_exit_word(event.land)}")
    if isinstance(event, Refused):
        return Line(Level.ERROR, refusal_text(event))
    if isinstance(event, Retrying):
        return Line(Level.INFO, f"no answer to '{event.label}', retrying ({event.attempt})")
    if isinstance(event, IntervalNotAccepted):
        r = event.result
        what = "no answer" if r is None else convert.MAV_RESULT_NAMES.get(r, str(r))
        return Line(
            Level.WARNING,
            f"the vehicle did not accept '{event.label}' ({what}); flying with its default rate",
        )
    if isinstance(event, ThrustIsClimbRate):
        return Line(
            Level.WARNING,
            "ArduPilot: in GUIDED_NOGPS the thrust of SET_ATTITUDE_TARGET is a climb-rate "
            "demand (0.5 = hold altitude) unless GUID_OPTIONS bit 3 (value 8) is set; this "
            "controller sends real normalized thrust, so set GUID_OPTIONS=8 first",
        )
    if isinstance(event, WaitingPrearm):
        missing = []
        if not event.prearm_ok:
            missing.append("pre-arm checks (SYS_STATUS)")
        if not event.position:
            missing.append("LOCAL_POSITION_NED (EKF origin)")
        said = f"; it says: '{event.vehicle_said}'" if event.vehicle_said else ""
        what = " and ".join(missing) or "fresh telemetry"
        return Line(Level.PHASE, f"still waiting for {what}: {event.waited_s:.0f} s{said}")
    if isinstance(event, PrearmPassed):
        return Line(
            Level.PHASE, f"pre-arm checks passed and position flowing after {event.waited_s:.0f} s"
        )
    if isinstance(event, AngleBoost):
        if not event.value:
            return Line(Level.INFO, "ATC_ANGLE_BOOST = 0: our thrust is flown as sent")
        return Line(
            Level.WARNING,
            f"ATC_ANGLE_BOOST = {event.value}: ArduPilot divides our thrust by cos(roll) "
            "cos(pitch) when tilted, which this controller already does; set ATC_ANGLE_BOOST = 0 "
            "(docs/flying.md) or the altitude swings in every manoeuvre",
        )
    if isinstance(event, HoverParam):
        return Line(Level.PHASE, f"the vehicle's {event.name} = {event.value:.3f}")
    if isinstance(event, GuidOptions):
        value = event.value
        if value & convert.ARDUPILOT_GUID_OPTIONS_REAL_THRUST:
            return Line(Level.INFO, f"GUID_OPTIONS = {value}: bit 3 set, thrust is real thrust")
        return Line(
            Level.WARNING,
            f"GUID_OPTIONS = {value}: bit 3 (value 8) is NOT set, so ArduPilot reads our "
            "thrust as a climb rate (0.5 = hold altitude); set GUID_OPTIONS to include 8",
        )
    if isinstance(event, TelemetryLate):
        return Line(
            Level.WARNING, f"telemetry late ({event.age_s:.2f} s): commanding a level hover"
        )
    if isinstance(event, TelemetryBack):
        return Line(Level.INFO, "telemetry back")
    if isinstance(event, VehicleText):
        return Line(Level.INFO, f"vehicle says: {event.text}")
    if isinstance(event, ClockJumped):
        jump_s = (event.to_ms - event.from_ms) / 1000.0
        return Line(
            Level.WARNING,
            f"the vehicle's clock jumped ({event.kind}, {jump_s:+.3f} s: time_boot_ms "
            f"{event.from_ms} -> {event.to_ms}); re-synchronised on it, flight time goes on "
            f"(jump {event.count})",
        )
    if isinstance(event, StampIgnored):
        return Line(
            Level.WARNING,
            f"ignored a LOCAL_POSITION_NED stamped {event.t_ms} ms while the last sample was at "
            f"{event.last_ms} ms (beyond the clock jump bounds; {event.count} so far)",
        )
    if isinstance(event, ControllerFailed):
        return Line(
            Level.WARNING,
            f"controller failed ({event.error_type}: {event.message}); hover sent",
        )
    return None
