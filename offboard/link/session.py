"""The offboard protocol session: no I/O, no clock of its own (``now`` is an argument).

Fed decoded MAVLink messages (``receive``), setpoints to send (``answer``, ``command``) and the
passing of time (``poll``), like a sans-I/O protocol object; everything it has to send and to
tell leaves through ``poll(now) -> Output(messages, events)``. It does the handshake (autopilot
HEARTBEAT, message intervals, a setpoint stream before the mode switch), the mode switch and
arming with COMMAND_ACK waiting and retries (``requests``), confirmation from the HEARTBEAT, the
keep-alive of the setpoint stream, the failsafe timers and the way out (hold, or land and disarm).

Phases and the moves between them are the table in ``phases``; events are the dataclasses of
``events``, worded (with the exit codes) by ``offboard.flight.outcome``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offboard.interfaces import Command, Observation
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
    VehicleView,
    WaitingPrearm,
    Why,
)
from offboard.link.phases import DEADLINES, TERMINAL, Deadline, Phase, Since, Trigger, next_phase
from offboard.link.requests import Completed, RequestQueue, Send
from offboard.link.telemetry import TelemetryAssembler
from offboard.protocol import ids
from offboard.protocol.modes import CopterMode, Px4Main, Px4Sub
from offboard.protocol.signing import Verdict

__all__ = ["Counters", "Output", "Phase", "Session", "SessionSettings"]

_EXIT_NAMES = ("EXIT_OK", "EXIT_NO_VEHICLE", "EXIT_REFUSED", "EXIT_FAILSAFE", "EXIT_INTERRUPTED")

# Modes that hold or land the vehicle by themselves: a failsafe need not ask for hold there.
_PX4_HOLDS_BY_ITSELF = (Px4Sub.LOITER, Px4Sub.RTL, Px4Sub.LAND, Px4Sub.PRECLAND)
_COPTER_HOLDS_BY_ITSELF = (
    CopterMode.LOITER,
    CopterMode.LAND,
    CopterMode.RTL,
    CopterMode.BRAKE,
    CopterMode.SMART_RTL,
)


ANGLE_BOOST_PARAM = "ATC_ANGLE_BOOST"  # ArduPilot: 1 = it boosts our thrust when tilted
SYS_STATUS_PREARM_CHECK = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK: the pre-arm checks pass

# The autopilot's own hover thrust (normalized 0..1), read once as a prior.
HOVER_PARAMS = {convert.PX4: "MPC_THR_HOVER", convert.ARDUPILOT: "MOT_THST_HOVER"}


def __getattr__(name: str) -> int:
    """``EXIT_*``: aliases of ``offboard.flight.outcome``'s, which owns the exit codes."""
    if name in _EXIT_NAMES:
        from offboard.flight import outcome

        return int(getattr(outcome, name))
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class SessionSettings:
    """Timing and behaviour of the session (seconds are wall-clock ``now`` seconds)."""

    control_rate_hz: float = 100.0
    heartbeat_rate_hz: float = 10.0  # asked of the vehicle, to see mode changes quickly
    connect_timeout_s: float = 10.0
    telemetry_timeout_s: float = 5.0  # streaming: for the first LOCAL_POSITION_NED, then between
    setpoint_lead_s: float = 1.0  # setpoints stream this long before the mode switch
    ack_timeout_s: float = 0.5
    ack_attempts: int = 5
    in_progress_timeout_s: float = 5.0
    confirm_timeout_s: float = 3.0  # for the HEARTBEAT to show what an ACK accepted
    # The setpoint stream never drops below 20 Hz: resent after 25 ms of nothing, which leaves
    # 25 ms for a loaded machine to be late by (a step that overruns runs in a worker thread).
    keepalive_period_s: float = 1.0 / 40.0
    stale_hover_s: float = 0.3  # telemetry older than this: level hover
    stale_abort_s: float = 1.0  # older than this: stop commanding, ask for hold
    leave_timeout_s: float = 3.0
    land_timeout_s: float = 60.0
    stop_timeout_s: float = 5.0  # after a failsafe, for the hold/land request to be answered
    bad_signature_fail_s: float = 3.0  # only wrongly signed packets for this long: refuse
    # No packet of any kind from the vehicle for this long, in any phase after connecting: it is
    # gone (refused before control, the failsafe while flying, failed on the way out).
    silent_timeout_s: float = 3.0
    # A HEARTBEAT that contradicts the phase (disarmed, or out of offboard, while arming or
    # flying) is believed when a second one at least this much later says so too with none
    # agreeing in between: HEARTBEAT carries no time stamp, and a link (or a stub that answers
    # commands at once while its telemetry queues) may deliver an older one after a newer one.
    contradiction_confirm_s: float = 0.2
    land: bool = False  # end (and fail safe) by landing and disarming instead of holding
    # A lockstep vehicle (the stub's --lockstep) advances a frame only on a setpoint answering
    # it: its samples are answered while it lands by itself too (outside offboard an autopilot
    # ignores the setpoint), else its clock would stand still until our silence timeout.
    lockstep: bool = False
    read_hover_param: bool = True  # ask for MPC_THR_HOVER / MOT_THST_HOVER (a prior)
    # ArduPilot: wait (streaming hover setpoints) for the SYS_STATUS pre-arm bit and the first
    # LOCAL_POSITION_NED (its EKF origin) before the mode switch; say so every prearm_report_s.
    wait_prearm: bool = True
    prearm_timeout_s: float = 120.0
    prearm_report_s: float = 5.0
    prearm_grace_s: float = 1.0  # for a first SYS_STATUS (ArduPilot sends >= 1 Hz from boot)


@dataclass
class Counters:
    """What the session counted (bad_signatures: wrongly signed; replayed_signatures: signed
    with our key but not newer than their stream; stale_signatures: signed with our key, a new
    stream more than a minute behind our clock; unsigned_rejected: unsigned while we sign)."""

    setpoints: int = 0
    """SET_ATTITUDE_TARGETs sent, of which:"""
    keepalive_resends: int = 0
    stale_hovers: int = 0
    commands_long: int = 0
    """COMMAND_LONGs sent (retries included), answered by:"""
    acks: int = 0
    results: dict[str, int] = field(default_factory=dict)
    bad_packets: int = 0
    """Packets that did not decode, of which signature rejections:"""
    bad_signatures: int = 0
    replayed_signatures: int = 0
    stale_signatures: int = 0
    unsigned_rejected: int = 0
    doubted_heartbeats: int = 0
    """HEARTBEATs that contradicted the phase, waiting for a second to confirm them."""


@dataclass(frozen=True)
class Output:
    """What the session has to send (pymavlink messages, in order) and to tell since last time."""

    messages: list[Any]
    events: list[Event]


def _is_power_of_ten(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1


def _trigger_of(result: int | None) -> Trigger:
    if result is None:
        return Trigger.NO_ANSWER
    return Trigger.ACK_ACCEPTED if result == ids.RESULT_ACCEPTED else Trigger.ACK_REFUSED


class Session:
    """One offboard session with one vehicle."""

    def __init__(
        self,
        hover_thrust: float,
        settings: SessionSettings | None = None,
        system_id: int | None = None,
        signing: bool = False,
        banner: str | None = None,
    ) -> None:
        self.s = settings or SessionSettings()
        self.hover_thrust = float(hover_thrust)
        self.signing = signing
        self.banner = banner
        self.telemetry = TelemetryAssembler(system_id)
        self.outcome: Outcome | None = None
        self.refused: Refused | None = None
        self.failsafe: Failsafe | None = None
        self.counters = Counters()
        self.offboard_t_s: float | None = None  # vehicle time when OFFBOARD was confirmed
        self.offboard_flight_t_s: float | None = None  # the same, jumps removed (vehicle_time_s)
        self.offboard_at: float | None = None  # ``now`` when OFFBOARD was confirmed
        # The caller holds the OFFBOARD request back while this is True (fly: until the
        # controller's step has been timed, issue 12); the stream and its deadlines go on.
        self.hold_offboard = False
        self.active_since: float | None = None
        self._phase = Phase.CONNECTING
        self._events: list[Event] = []
        self._outbox: list[Any] = []
        self._requests = RequestQueue(
            self.s.ack_timeout_s, self.s.ack_attempts, self.s.in_progress_timeout_s
        )
        self._started: float | None = None
        self._phase_since = 0.0
        self._last_heartbeat_sent = -1e9
        self._last_setpoint_sent = -1e9
        self._last_sample_at: float | None = None  # wall time of the last new sample
        self._last_packet_at: float | None = None  # of the last packet from the vehicle
        self._first_bad_signature_at: float | None = None
        self._signature_verified = False  # a packet passed the signature check (we sign)
        self._accepted_at: float | None = None  # the ACK of the confirm-awaiting request
        self._stale_warned = False
        self._contradicted_at: float | None = None  # first HEARTBEAT contradicting the phase
        self._answered_t_s = 0.0  # the sample time of the last setpoint answering a sample
        self._last_command: Command | None = None
        self._interrupted = False
        self._landing_disarm_sent = False
        self.vehicle_hover_thrust: float | None = None  # the autopilot's hover parameter
        self.prearm_ok: bool | None = None  # SYS_STATUS pre-arm health bit; None: not seen
        self._prearm_reported = 0.0

    # --- properties -------------------------------------------------------------------------

    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def vehicle(self) -> Any:
        return self.telemetry.vehicle

    @property
    def finished(self) -> bool:
        return self._phase in TERMINAL

    @property
    def controlling(self) -> bool:
        """True when the controller's commands are to be sent (active and the vehicle agrees)."""
        return self._phase == Phase.ACTIVE and self.telemetry.control_active

    @property
    def streaming(self) -> bool:
        """Whether setpoints are to go out now (each sample answered, keep-alive running)."""
        return self._phase in (
            Phase.STREAMING,
            Phase.PREARM,
            Phase.OFFBOARD,
            Phase.ARMING,
            Phase.ACTIVE,
            Phase.LEAVING,
        )

    def telemetry_age_s(self, now: float) -> float:
        return float("inf") if self._last_sample_at is None else now - self._last_sample_at

    # --- inputs -----------------------------------------------------------------------------

    def start(self, now: float) -> None:
        self._started = now
        self._phase_since = now

    def receive(self, msg: Any, now: float) -> Observation | None:
        """Consume one decoded message; returns a new observation when there is one."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._bad_data(msg, now)
            return None
        self._signature_verified = self._signature_verified or self.signing
        tel = self.telemetry
        jumps, ignored = tel.clock_jumps, tel.jump_samples
        last = tel.last_position
        obs = tel.feed(msg)
        if tel.clock_jumps != jumps and tel.last_jump is not None:
            j = tel.last_jump
            self._event(ClockJumped(j.kind.value, j.from_ms, j.to_ms, tel.clock_jumps))
        if tel.jump_samples != ignored and last is not None and _is_power_of_ten(ignored + 1):
            self._event(StampIgnored(int(msg.time_boot_ms), int(last.time_boot_ms), ignored + 1))
        v = self.telemetry.vehicle
        if v is None or msg.get_srcSystem() != v.system_id:
            return None
        self._last_packet_at = now
        if obs is not None:
            self._last_sample_at = now
            if self._stale_warned:
                self._stale_warned = False
                self._event(TelemetryBack())
        if kind == "COMMAND_ACK":
            self._ack(msg, now)
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == v.component_id:
            self._heartbeat(now)
        elif kind == "STATUSTEXT":
            self._event(VehicleText(convert.text_of(msg.text)))
        elif kind == "SYS_STATUS":
            bit = SYS_STATUS_PREARM_CHECK
            if msg.onboard_control_sensors_present & bit:
                self.prearm_ok = bool(msg.onboard_control_sensors_health & bit)
        elif kind == "PARAM_VALUE" and convert.text_of(msg.param_id) == "GUID_OPTIONS":
            self._guid_options(msg, now)
        elif kind == "PARAM_VALUE" and convert.text_of(msg.param_id) == ANGLE_BOOST_PARAM:
            self._event(AngleBoost(int(msg.param_value)))
        elif kind == "PARAM_VALUE" and convert.text_of(msg.param_id) in HOVER_PARAMS.values():
            value = float(msg.param_value)
            if self.vehicle_hover_thrust is None and 0.0 < value < 1.0:
                self.vehicle_hover_thrust = value
                self._event(HoverParam(convert.text_of(msg.param_id), value))
        return obs

    def _guid_options(self, msg: Any, now: float) -> None:
        """ArduPilot's GUID_OPTIONS read back: without bit 3 it would take our thrust for a
        climb rate, so the session refuses before arming (after arming it only warns)."""
        value = int(msg.param_value) if np.isfinite(msg.param_value) else 0
        self._event(GuidOptions(value))
        v = self.vehicle
        if v is None or v.kind != convert.ARDUPILOT:
            return
        before_arming = (Phase.STREAMING, Phase.PREARM, Phase.OFFBOARD, Phase.ARMING)
        if value & convert.ARDUPILOT_GUID_OPTIONS_REAL_THRUST or self._phase not in before_arming:
            return
        refused = Refused(Why.GUID_OPTIONS, Step.STREAM, self._phase, value=value, mode=v.mode)
        self._refuse(now, Trigger.THRUST_IS_CLIMB_RATE, refused)

    def _bad_data(self, msg: Any, now: float) -> None:
        self.counters.bad_packets += 1
        reason = str(getattr(msg, "reason", ""))
        if "signature" not in reason.lower():
            return
        data = bytes(msg.get_msgbuf())
        signed = len(data) > 2 and data[0] == 0xFD and data[2] & 1
        if signed and Verdict.TOO_OLD.value in reason:  # our key, the vehicle's clock is behind
            self.counters.stale_signatures += 1
            return
        if signed and Verdict.REPLAYED.value in reason:  # our key: a replay or reordered
            self.counters.replayed_signatures += 1
            return
        if signed:
            self.counters.bad_signatures += 1
        else:
            self.counters.unsigned_rejected += 1
        if self._first_bad_signature_at is None:
            self._first_bad_signature_at = now

    def answer(self, obs: Observation, now: float) -> bool:
        """Queue the setpoint that answers a new sample when the controller is not in charge.

        Returns whether one was queued (it leaves with the next ``poll``).
        """
        landing_in_lockstep = self.s.lockstep and self._phase == Phase.LANDING
        if not (self.streaming or landing_in_lockstep) or self.controlling:
            return False
        v = self.vehicle
        if self._phase in (Phase.LEAVING, Phase.ACTIVE, Phase.LANDING):
            yaw = float(obs.euler_rad[2]) if obs.euler_rad is not None else 0.0
            msg = convert.level_attitude_target(
                obs.t_s, yaw, self.hover_thrust, v.system_id, v.component_id
            )
        else:
            msg = convert.set_attitude_target(self.hover(obs.t_s), v.system_id, v.component_id)
        self._send_setpoint(msg, now)
        self._answered_t_s = obs.t_s
        return True

    def command(self, cmd: Command, now: float) -> None:
        """Queue the SET_ATTITUDE_TARGET of a controller command (already finalized, clamped)."""
        v = self.vehicle
        self._last_command = cmd
        self._send_setpoint(convert.set_attitude_target(cmd, v.system_id, v.component_id), now)
        self._answered_t_s = cmd.t_s

    def note(self, event: ControllerFailed) -> None:
        """Queue an event of the caller's for the user, in order with the session's own."""
        self._event(event)

    def stop(self, now: float, interrupted: bool = False) -> None:
        """End the flight: hold (or land with --land) and finish; interrupted = Ctrl-C."""
        self._interrupted = self._interrupted or interrupted
        if self.finished or self._phase in (Phase.LEAVING, Phase.LANDING, Phase.STOPPING):
            return
        v = self.vehicle
        if v is None or not (v.offboard or self._phase in (Phase.ACTIVE, Phase.ARMING)):
            self._finish(now, Trigger.STOP, Outcome.INTERRUPTED if interrupted else Outcome.OK)
            return
        self._clear_commands()
        self._go(Trigger.STOP, Phase.LEAVING, now, VehicleView.of(v))
        self._requests.add(Step.LEAVE, self._exit_request())

    # --- output -----------------------------------------------------------------------------

    def hover(self, t_s: float) -> Command:
        return Command(t_s, self.hover_thrust, np.zeros(3))

    def poll(self, now: float, keepalive: bool = True) -> Output:
        """Let time pass to ``now`` (timers, retries, keep-alive); returns all there is to send
        and to tell, in order. ``keepalive=False``: no keep-alive setpoint this time (a lockstep
        vehicle whose clock has not started has no frame to answer: a setpoint then would
        race its first frames)."""
        if self._started is None:
            self.start(now)
        if not self.finished:
            if now - self._last_heartbeat_sent >= 1.0:
                self._last_heartbeat_sent = now
                self._outbox.append(convert.heartbeat())
            self._timers(now)
            self._commands(now)
            if keepalive:
                self._keepalive(now)
        # Setpoints last: a lockstep vehicle advances its clock on the setpoint, so a command
        # of the same pass must reach it first to take effect at the same frame on every run.
        setpoints = [m for m in self._outbox if m.get_type() == "SET_ATTITUDE_TARGET"]
        others = [m for m in self._outbox if m.get_type() != "SET_ATTITUDE_TARGET"]
        out = Output(others + setpoints, self._events)
        self._outbox, self._events = [], []
        return out

    # --- phase changes ----------------------------------------------------------------------

    def _event(self, event: Event) -> None:
        self._events.append(event)

    def _go(
        self, trigger: Trigger, target: Phase, now: float, vehicle: VehicleView | None = None
    ) -> None:
        """The one way to change phase: checked against phases.TRANSITIONS."""
        old = self._phase
        self._phase = next_phase(old, trigger, target)
        self._phase_since = now
        self._contradicted_at = None
        self._event(PhaseChanged(old, target, trigger, vehicle, self.s.land))

    def _view(self) -> VehicleView | None:
        v = self.vehicle
        return VehicleView.of(v) if v is not None else None

    def _finish(
        self, now: float, trigger: Trigger, outcome: Outcome, refused: Refused | None = None
    ) -> None:
        if self._interrupted and outcome in (Outcome.OK, Outcome.REFUSED):
            outcome = Outcome.INTERRUPTED
        self.outcome = outcome
        self.refused = refused
        self._clear_commands()
        ok = outcome in (Outcome.OK, Outcome.INTERRUPTED)
        self._go(trigger, Phase.DONE if ok else Phase.FAILED, now, self._view())
        failsafe = self.failsafe if outcome == Outcome.FAILSAFE else None
        self._event(Finished(outcome, refused, failsafe))

    def _refuse(self, now: float, trigger: Trigger, refused: Refused) -> None:
        outcome = Outcome.NO_VEHICLE if refused.why == Why.NO_HEARTBEAT else Outcome.REFUSED
        self._finish(now, trigger, outcome, refused)

    def _failsafe(self, now: float, trigger: Trigger, failsafe: Failsafe) -> None:
        """Stop commanding at once; ask for hold (or land) unless already there; exit 5."""
        self.failsafe = failsafe
        self._event(failsafe)
        self._clear_commands()
        v = self.vehicle
        self._go(trigger, Phase.STOPPING, now, VehicleView.of(v))
        want = convert.mode_from_params(v.kind or convert.PX4, self._exit_params())
        if not v.armed or v.custom_mode == want or self._is_safe_mode(v):
            self._finish(now, Trigger.ALREADY_SAFE, Outcome.FAILSAFE)
            return
        self._event(ExitRequested(self.s.land))
        self._requests.add(Step.FAILSAFE_EXIT, self._exit_request())

    def _is_safe_mode(self, v: Any) -> bool:
        """Already in a mode that lands or holds by itself (AUTO.* for PX4, LAND/RTL/...)."""
        if v.kind == convert.PX4:
            main, sub = convert.px4_mode(v.custom_mode)
            if self.s.land:
                return main == Px4Main.AUTO and sub in (Px4Sub.LAND, Px4Sub.PRECLAND)
            return main == Px4Main.AUTO and sub in _PX4_HOLDS_BY_ITSELF
        if self.s.land:
            return v.custom_mode == CopterMode.LAND
        return v.custom_mode in _COPTER_HOLDS_BY_ITSELF

    def _exit_params(self) -> tuple[float, float, float]:
        v = self.vehicle
        return convert.hold_mode_params(v.kind or convert.PX4, self.s.land)

    def _exit_request(self) -> convert.CommandLong:
        v = self.vehicle
        params = self._exit_params()
        label = convert.mode_name(v.kind, convert.mode_from_params(v.kind or convert.PX4, params))
        return convert.set_mode(params, f"switch to {label}")

    def _clear_commands(self) -> None:
        self._requests.clear()
        self._accepted_at = None

    # --- the wire: requests and setpoints ----------------------------------------------------

    def _send_setpoint(self, msg: Any, now: float) -> None:
        self._outbox.append(msg)
        self._last_setpoint_sent = now
        self.counters.setpoints += 1

    def _commands(self, now: float) -> None:
        """Send the next COMMAND_LONG, retry on no ACK, give up after ack_attempts."""
        action = self._requests.poll(now)
        if isinstance(action, Completed):
            self._completed(action, now)
        elif isinstance(action, Send):
            v = self.vehicle
            self._outbox.append(
                action.request.message(v.system_id, v.component_id, action.confirmation)
            )
            self.counters.commands_long += 1
            if action.attempt > 1:
                self._event(Retrying(action.request.label, action.attempt))

    def _ack(self, msg: Any, now: float) -> None:
        self.counters.acks += 1
        if not self._requests.expects(msg.command):
            return
        name = convert.MAV_RESULT_NAMES.get(msg.result, str(msg.result))
        self.counters.results[name] = self.counters.results.get(name, 0) + 1
        done = self._requests.ack(msg.command, msg.result, now)
        if done is not None:
            self._completed(done, now)

    def _completed(self, done: Completed, now: float) -> None:
        """A request was answered (or never): what that means depends on which one it was."""
        step, result, trigger = done.step, done.result, _trigger_of(done.result)
        accepted = result == ids.RESULT_ACCEPTED
        if step == Step.MESSAGE_INTERVAL:
            if accepted:
                return
            if result is None and self._unkeyed():
                self._refuse(now, trigger, self._refusal(step, done.request, None))
                return
            self._event(IntervalNotAccepted(done.request.label, result))
        elif step in (Step.OFFBOARD, Step.ARM):
            waiting = Phase.OFFBOARD if step == Step.OFFBOARD else Phase.ARMING
            if self._phase != waiting:
                return  # the heartbeat already showed it
            if accepted:
                self._accepted_at = now
                return
            self._refuse(now, trigger, self._refusal(step, done.request, result))
        elif step in (Step.LEAVE, Step.DISARM):
            if not accepted:  # a leave accepted is confirmed by the heartbeat (_heartbeat)
                self._refuse(now, trigger, self._refusal(step, done.request, result))
        elif step == Step.FAILSAFE_EXIT:
            self._finish(now, trigger, Outcome.FAILSAFE)

    def _refusal(self, step: Step, req: convert.CommandLong, result: int | None) -> Refused:
        v = self.vehicle
        return Refused(
            Why.NO_ANSWER if result is None else Why.REJECTED,
            step,
            self._phase,
            label=req.label,
            result=result,
            attempts=self.s.ack_attempts,
            mode=v.mode,
            kind=v.kind,
            unkeyed=self._unkeyed(),
            vehicle_said=self.telemetry.last_statustext,
        )

    def _unkeyed(self) -> bool:
        """The vehicle signs its packets and we have no key, so it ignores us."""
        v = self.vehicle
        return bool(v is not None and v.signed and not self.signing)

    def _keepalive(self, now: float) -> None:
        """Resend the last setpoint (or a level hover if telemetry is late) at >= 20 Hz."""
        if not self.streaming or now - self._last_setpoint_sent < self.s.keepalive_period_s:
            return
        v = self.vehicle
        obs = self.telemetry.last_observation
        # A keep-alive carries the time of the last sample answered, never a newer one: the
        # controller may be stepping on that one (in a worker thread), and a log reader pairs
        # each sample with the first setpoint bearing its time (offboard.link.tlog).
        t_s = self._answered_t_s
        age = self.telemetry_age_s(now)
        if self._phase in (Phase.ACTIVE, Phase.LEAVING) and age > self.s.stale_hover_s:
            if not self._stale_warned:
                self._stale_warned = True
                self._event(TelemetryLate(age))
            yaw = float(obs.euler_rad[2]) if obs is not None and obs.euler_rad is not None else 0.0
            msg = convert.level_attitude_target(
                t_s, yaw, self.hover_thrust, v.system_id, v.component_id
            )
            self.counters.stale_hovers += 1
        elif self.controlling and self._last_command is not None:
            msg = convert.set_attitude_target(self._last_command, v.system_id, v.component_id)
            self.counters.keepalive_resends += 1
        elif self._phase in (Phase.LEAVING, Phase.ACTIVE):
            yaw = float(obs.euler_rad[2]) if obs is not None and obs.euler_rad is not None else 0.0
            msg = convert.level_attitude_target(
                t_s, yaw, self.hover_thrust, v.system_id, v.component_id
            )
            self.counters.keepalive_resends += 1
        else:
            msg = convert.set_attitude_target(self.hover(t_s), v.system_id, v.component_id)
            self.counters.keepalive_resends += 1
        self._send_setpoint(msg, now)

    # --- heartbeat and timers: what triggers each phase change --------------------------------

    def _heartbeat(self, now: float) -> None:
        v = self.vehicle
        ph = self._phase
        if ph == Phase.CONNECTING:
            self._connected(now)
        elif ph == Phase.OFFBOARD and v.offboard:
            self._offboard_confirmed(now)
        elif ph == Phase.ARMING:
            if v.offboard:
                self._contradicted_at = None
                if v.armed:
                    self._armed(now)
            elif self._contradiction_confirmed(now):
                self._refuse(
                    now,
                    Trigger.LEFT_OFFBOARD,
                    Refused(Why.LEFT_OFFBOARD, Step.ARM, ph, mode=v.mode, kind=v.kind),
                )
        elif ph == Phase.ACTIVE:
            if v.armed and v.offboard:
                self._contradicted_at = None
            elif not self._contradiction_confirmed(now):
                pass
            elif not v.armed:
                self._failsafe(now, Trigger.DISARMED, Failsafe(Cause.DISARMED, v.mode, v.kind))
            else:
                self._failsafe(
                    now, Trigger.LEFT_OFFBOARD, Failsafe(Cause.LEFT_OFFBOARD, v.mode, v.kind)
                )
        elif ph == Phase.LEAVING and not v.offboard:
            if self.s.land:
                self._go(Trigger.LEFT_OFFBOARD, Phase.LANDING, now, VehicleView.of(v))
            else:
                self._finish(now, Trigger.LEFT_OFFBOARD, Outcome.OK)
        elif ph == Phase.LANDING:
            self._check_landed(now)

    def _contradiction_confirmed(self, now: float) -> bool:
        """A HEARTBEAT contradicts the phase: believed only when one came at least
        contradiction_confirm_s before it with none agreeing since (SessionSettings)."""
        if self._contradicted_at is None:
            self._contradicted_at = now
            self.counters.doubted_heartbeats += 1
            return False
        return now - self._contradicted_at >= self.s.contradiction_confirm_s - 1e-9

    def _since(self, since: Since) -> float | None:
        """When a deadline's clock started; None: it has not."""
        if since is Since.PHASE_START:
            return self._phase_since
        if since is Since.PHASE_START_NO_SAMPLE:
            return self._phase_since if self._last_sample_at is None else None
        if since is Since.LAST_SAMPLE:
            return self._last_sample_at
        if since is Since.FIRST_BAD_SIGNATURE:  # only while no packet verified
            return None if self._signature_verified else self._first_bad_signature_at
        if since is Since.LAST_PACKET:
            return self._last_packet_at
        return self._accepted_at

    def _timers(self, now: float) -> None:
        if self._phase == Phase.LANDING:
            self._check_landed(now)
            if self.finished:
                return
        if self._phase == Phase.PREARM:
            self._prearm_poll(now)
        for deadline in DEADLINES[self._phase]:
            since = self._since(deadline.since)
            if since is not None and deadline.passed(since, getattr(self.s, deadline.setting), now):
                self._deadline_passed(deadline, now)
                return
        ready = (
            self._phase == Phase.STREAMING
            and now - self._phase_since >= self.s.setpoint_lead_s
            and self.telemetry_age_s(now) <= self.s.stale_hover_s
            and self._requests.idle
            and not self.hold_offboard
        )
        if ready:
            self._request_offboard(now)

    def _deadline_passed(self, deadline: Deadline, now: float) -> None:
        ph, trigger, v = self._phase, deadline.trigger, self.vehicle
        limit = float(getattr(self.s, deadline.setting))
        age = self.telemetry_age_s(now)
        step = {
            Phase.CONNECTING: Step.CONNECT,
            Phase.STREAMING: Step.STREAM,
            Phase.OFFBOARD: Step.OFFBOARD,
            Phase.ARMING: Step.ARM,
            Phase.LEAVING: Step.LEAVE,
            Phase.LANDING: Step.LAND,
        }.get(ph, Step.FAILSAFE_EXIT)
        if trigger == Trigger.SILENT and ph not in (Phase.ACTIVE, Phase.STOPPING):
            silent = now - (self._last_packet_at if self._last_packet_at is not None else now)
            step = Step.STREAM if ph == Phase.PREARM else step
            refusal = Refused(Why.SILENT, step, ph, limit_s=limit, age_s=silent, mode=v.mode)
            self._refuse(now, trigger, refusal)
        elif ph == Phase.PREARM:
            refusal = Refused(
                Why.PREARM,
                Step.STREAM,
                ph,
                limit_s=limit,
                label="position" if self.prearm_ok else "pre-arm",  # what was still missing
                vehicle_said=self.telemetry.last_statustext,
            )
            self._refuse(now, trigger, refusal)
        elif ph == Phase.CONNECTING:
            if self._first_bad_signature_at is not None and not self._signature_verified:
                self._refuse(now, trigger, self._signature_refusal())
            elif self.counters.stale_signatures and not self._signature_verified:
                packets = self.counters.stale_signatures
                self._refuse(
                    now, trigger, Refused(Why.SIGNING_CLOCK_BEHIND, step, ph, packets=packets)
                )
            else:
                self._refuse(now, trigger, Refused(Why.NO_HEARTBEAT, step, ph, limit_s=limit))
        elif ph == Phase.ACTIVE:
            self._failsafe(now, trigger, Failsafe(Cause.TELEMETRY_LOST, v.mode, v.kind, age))
        elif ph == Phase.STOPPING:
            self._finish(now, trigger, Outcome.FAILSAFE)
        elif trigger == Trigger.TELEMETRY_STALE:
            self._refuse(now, trigger, Refused(Why.TELEMETRY_LOST, step, ph, age_s=age))
        elif ph == Phase.STREAMING:
            why = Why.NO_POSITION
            self._refuse(
                now, trigger, Refused(why, step, ph, limit_s=limit, unkeyed=self._unkeyed())
            )
        elif ph in (Phase.OFFBOARD, Phase.ARMING):
            confirm = Refused(
                Why.NOT_CONFIRMED, step, ph, label=self._confirm_label, mode=v.mode, limit_s=limit
            )
            self._refuse(now, trigger, confirm)
        elif ph == Phase.LEAVING:
            self._refuse(now, trigger, Refused(Why.STAYED, step, ph, mode=v.mode, limit_s=limit))
        else:
            self._refuse(now, trigger, Refused(Why.NOT_LANDED, step, ph, limit_s=limit))

    def _signature_refusal(self) -> Refused:
        c = self.counters
        ph = self._phase
        if c.bad_signatures and self.signing:
            return Refused(Why.SIGNATURES_DIFFER, Step.CONNECT, ph, packets=c.bad_signatures)
        return Refused(Why.UNSIGNED_REJECTED, Step.CONNECT, ph, packets=c.unsigned_rejected)

    # --- the handshake steps -------------------------------------------------------------------

    _confirm_label = ""

    def _connected(self, now: float) -> None:
        v = self.vehicle
        self._go(Trigger.HEARTBEAT, Phase.STREAMING, now, VehicleView.of(v))
        # Greet the vehicle at once: a udpin link had nobody to send our first HEARTBEAT to,
        # and a lockstep vehicle starts its clock on our first packet (waiting a second for
        # the next one was 1-3 s of every lockstep flight, a vehicle clock standing still).
        self._last_heartbeat_sent = -1e9
        if v.kind is None:
            unknown = Refused(
                Why.UNKNOWN_AUTOPILOT, Step.CONNECT, self._phase, autopilot=v.autopilot
            )
            self._refuse(now, Trigger.UNFIT, unknown)
            return
        if v.offboard and v.armed:
            taken = Refused(Why.ALREADY_ARMED, Step.CONNECT, self._phase, mode=v.mode, kind=v.kind)
            self._refuse(now, Trigger.UNFIT, taken)
            return
        if v.kind == convert.ARDUPILOT:
            self._event(ThrustIsClimbRate())
            self._outbox.append(
                convert.param_request_read(v.system_id, v.component_id, "GUID_OPTIONS")
            )
        hover_param = HOVER_PARAMS.get(v.kind or "")
        if self.s.read_hover_param and hover_param is not None:
            self._outbox.append(
                convert.param_request_read(v.system_id, v.component_id, hover_param)
            )
        if v.kind == convert.ARDUPILOT:
            self._outbox.append(
                convert.param_request_read(v.system_id, v.component_id, ANGLE_BOOST_PARAM)
            )
        if self.banner:
            self._outbox.append(convert.statustext(self.banner))
        rate = self.s.control_rate_hz
        intervals = [
            (ids.MSG_LOCAL_POSITION_NED, "LOCAL_POSITION_NED", rate),
            (ids.MSG_ATTITUDE, "ATTITUDE", rate),
            (ids.MSG_HEARTBEAT, "HEARTBEAT", self.s.heartbeat_rate_hz),
        ]
        prearm = self.s.wait_prearm and v.kind == convert.ARDUPILOT
        if prearm:
            intervals.append((ids.MSG_SYS_STATUS, "SYS_STATUS", 2.0))
        for msg_id, name, hz in intervals:
            self._requests.add(
                Step.MESSAGE_INTERVAL, convert.set_message_interval(msg_id, hz, name)
            )
        self._event(Streaming(self.hover_thrust))
        if prearm:
            self._prearm_reported = now
            self._go(Trigger.WAIT_PREARM, Phase.PREARM, now, VehicleView.of(v))

    def _prearm_poll(self, now: float) -> None:
        """PREARM: on to STREAMING (its clock restarts) once the pre-arm bit is set and fresh
        position telemetry flows (a vehicle whose SYS_STATUS has no pre-arm bit: position only);
        meanwhile say what is awaited every prearm_report_s."""
        waited = now - self._phase_since
        fresh = self.telemetry_age_s(now) <= self.s.stale_hover_s
        # A vehicle that reports no pre-arm bit in SYS_STATUS (None after prearm_grace_s)
        # waits for position only.
        known = self.prearm_ok is not None or waited >= self.s.prearm_grace_s
        if known and self.prearm_ok is not False and fresh:
            self._go(Trigger.PREARM_OK, Phase.STREAMING, now, self._view())
            self._event(PrearmPassed(waited))
            return
        if now - self._prearm_reported >= self.s.prearm_report_s:
            self._prearm_reported = now
            self._event(
                WaitingPrearm(
                    waited,
                    self.telemetry.last_statustext,
                    prearm_ok=bool(self.prearm_ok),
                    position=self._last_sample_at is not None,
                )
            )

    def _request_offboard(self, now: float) -> None:
        v = self.vehicle
        self._go(Trigger.READY, Phase.OFFBOARD, now, VehicleView.of(v))
        if v.offboard:
            self._offboard_confirmed(now)
            return
        label = convert.offboard_label(v.kind)
        req = convert.set_mode(convert.offboard_mode_params(v.kind), f"switch to {label}")
        self._confirm_label = req.label
        self._requests.add(Step.OFFBOARD, req)

    def _offboard_confirmed(self, now: float) -> None:
        self._accepted_at = None
        v = self.vehicle
        obs = self.telemetry.last_observation
        self.offboard_t_s = obs.t_s if obs is not None else None
        self.offboard_flight_t_s = self.telemetry.vehicle_time_s
        self.offboard_at = now
        self._go(Trigger.SHOWS_OFFBOARD, Phase.ARMING, now, VehicleView.of(v))
        if v.armed:
            self._armed(now)
            return
        req = convert.arm_disarm(True)
        self._confirm_label = req.label
        self._requests.add(Step.ARM, req)

    def _armed(self, now: float) -> None:
        self._accepted_at = None
        self.active_since = now
        self._go(Trigger.SHOWS_ARMED, Phase.ACTIVE, now, self._view())

    def _check_landed(self, now: float) -> None:
        v = self.vehicle
        on_ground = v.landed_state == ids.LANDED_STATE_ON_GROUND
        if not v.armed:
            self._finish(now, Trigger.LANDED, Outcome.OK)
            return
        if on_ground and not self._landing_disarm_sent:
            self._landing_disarm_sent = True
            self._requests.add(Step.DISARM, convert.arm_disarm(False))
