"""The offboard protocol session: no I/O, no clock of its own (``now`` is an argument).

Fed decoded MAVLink messages (``receive``) and asked for what to send (``poll``, ``answer``,
``command``), like a sans-I/O protocol object. It does the handshake (autopilot HEARTBEAT,
message intervals, a setpoint stream before the mode switch), the mode switch and arming with
COMMAND_ACK waiting and retries, confirmation from the HEARTBEAT, the keep-alive of the setpoint
stream, the failsafe timers and the way out (hold, or land and disarm).

Phases: connecting -> streaming -> offboard -> arming -> active -> leaving [-> landing] -> done;
any refusal or failsafe ends in ``failed`` with an exit code and a reason in plain words.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.interfaces import Command, Observation
from offboard.link import convert
from offboard.link.telemetry import TelemetryAssembler

EXIT_OK = 0
EXIT_NO_VEHICLE = 3
EXIT_REFUSED = 4
EXIT_FAILSAFE = 5
EXIT_INTERRUPTED = 130


class Phase(StrEnum):
    CONNECTING = "connecting"
    STREAMING = "streaming"
    OFFBOARD = "offboard"
    ARMING = "arming"
    ACTIVE = "active"
    LEAVING = "leaving"  # asked for hold/land after a normal end; level hover until it switches
    LANDING = "landing"  # --land: waiting to be on the ground, then disarm
    STOPPING = "stopping"  # failsafe: no more setpoints; asking for hold/land once
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class SessionSettings:
    """Timing and behaviour of the session (seconds are wall-clock ``now`` seconds)."""

    control_rate_hz: float = 100.0
    heartbeat_rate_hz: float = 10.0  # asked of the vehicle, to see mode changes quickly
    connect_timeout_s: float = 10.0
    telemetry_timeout_s: float = 5.0  # after connecting, for the first LOCAL_POSITION_NED
    setpoint_lead_s: float = 1.0  # setpoints stream this long before the mode switch
    ack_timeout_s: float = 0.5
    ack_attempts: int = 5
    in_progress_timeout_s: float = 5.0
    confirm_timeout_s: float = 3.0  # for the HEARTBEAT to show what an ACK accepted
    keepalive_period_s: float = 1.0 / 30.0  # the setpoint stream never drops below 20 Hz
    stale_hover_s: float = 0.3  # telemetry older than this: level hover
    stale_abort_s: float = 1.0  # older than this: stop commanding, ask for hold
    leave_timeout_s: float = 3.0
    land_timeout_s: float = 60.0
    bad_signature_fail_s: float = 3.0  # only wrongly signed packets for this long: refuse
    land: bool = False  # end (and fail safe) by landing and disarming instead of holding


@dataclass(frozen=True)
class Event:
    """Something to tell the user: kind is 'phase', 'warning', 'info' or 'error'."""

    kind: str
    text: str


@dataclass
class _Pending:
    request: convert.CommandLong
    on_done: Any  # callable(result: int | None, now: float) -> None; None = no ACK at all
    attempts: int = 0
    sent_at: float = -1e9
    deadline: float = 0.0


@dataclass
class Counters:
    setpoints: int = 0
    keepalive_resends: int = 0
    stale_hovers: int = 0
    commands_long: int = 0
    acks: int = 0
    bad_packets: int = 0
    bad_signatures: int = 0
    unsigned_rejected: int = 0
    results: dict[str, int] = field(default_factory=dict)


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
        self.phase = Phase.CONNECTING
        self.exit_code: int | None = None
        self.reason: str | None = None
        self.failsafe: str | None = None
        self.events: deque[Event] = deque()
        self.counters = Counters()
        self.offboard_t_s: float | None = None  # vehicle time when OFFBOARD was confirmed
        self.active_since: float | None = None
        self._started: float | None = None
        self._phase_since = 0.0
        self._last_heartbeat_sent = -1e9
        self._last_setpoint_sent = -1e9
        self._last_sample_at: float | None = None  # wall time of the last new sample
        self._first_bad_signature_at: float | None = None
        self._stale_warned = False
        self._pending: _Pending | None = None
        self._queue: deque[_Pending] = deque()
        self._outbox: list[Any] = []
        self._last_command: Command | None = None
        self._confirm_deadline: float | None = None
        self._interrupted = False
        self._end_reason = "done"
        self._landing_disarm_sent = False

    # --- properties -------------------------------------------------------------------------

    @property
    def vehicle(self) -> Any:
        return self.telemetry.vehicle

    @property
    def finished(self) -> bool:
        return self.phase in (Phase.DONE, Phase.FAILED)

    @property
    def controlling(self) -> bool:
        """True when the controller's commands are to be sent (active and the vehicle agrees)."""
        return self.phase == Phase.ACTIVE and self.telemetry.control_active

    @property
    def streaming(self) -> bool:
        """Whether setpoints are to go out now (each sample answered, keep-alive running)."""
        return self.phase in (
            Phase.STREAMING,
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
        obs = self.telemetry.feed(msg)
        v = self.telemetry.vehicle
        if v is None or msg.get_srcSystem() != v.system_id:
            return None
        if obs is not None:
            self._last_sample_at = now
            if self._stale_warned:
                self._stale_warned = False
                self._event("info", "telemetry back")
        if kind == "COMMAND_ACK":
            self._ack(msg, now)
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == v.component_id:
            self._heartbeat(now)
        elif kind == "STATUSTEXT":
            self._event("info", f"vehicle says: {convert.text_of(msg.text)}")
        elif kind == "PARAM_VALUE" and convert.text_of(msg.param_id) == "GUID_OPTIONS":
            value = int(msg.param_value)
            if value & convert.ARDUPILOT_GUID_OPTIONS_REAL_THRUST:
                self._event("info", f"GUID_OPTIONS = {value}: bit 3 set, thrust is real thrust")
            else:
                self._event(
                    "warning",
                    f"GUID_OPTIONS = {value}: bit 3 (value 8) is NOT set, so ArduPilot reads our "
                    "thrust as a climb rate (0.5 = hold altitude); set GUID_OPTIONS to include 8",
                )
        return obs

    def _bad_data(self, msg: Any, now: float) -> None:
        self.counters.bad_packets += 1
        reason = str(getattr(msg, "reason", ""))
        if "signature" not in reason.lower():
            return
        data = bytes(msg.get_msgbuf())
        signed = len(data) > 2 and data[0] == 0xFD and data[2] & 1
        if signed:
            self.counters.bad_signatures += 1
        else:
            self.counters.unsigned_rejected += 1
        if self._first_bad_signature_at is None:
            self._first_bad_signature_at = now

    # --- outputs ----------------------------------------------------------------------------

    def answer(self, obs: Observation, now: float) -> Any | None:
        """The setpoint that answers a new sample when the controller is not in charge."""
        if not self.streaming or self.controlling:
            return None
        v = self.vehicle
        if self.phase == Phase.LEAVING or self.phase == Phase.ACTIVE:
            yaw = float(obs.euler_rad[2]) if obs.euler_rad is not None else 0.0
            msg = convert.level_attitude_target(
                obs.t_s, yaw, self.hover_thrust, v.system_id, v.component_id
            )
        else:
            msg = convert.set_attitude_target(self.hover(obs.t_s), v.system_id, v.component_id)
        self._setpoint_sent(now)
        return msg

    def command(self, cmd: Command, now: float) -> Any:
        """The SET_ATTITUDE_TARGET for a controller command (already finalized and clamped)."""
        v = self.vehicle
        self._last_command = cmd
        self._setpoint_sent(now)
        return convert.set_attitude_target(cmd, v.system_id, v.component_id)

    def hover(self, t_s: float) -> Command:
        return Command(t_s, self.hover_thrust, np.zeros(3))

    def _setpoint_sent(self, now: float) -> None:
        self._last_setpoint_sent = now
        self.counters.setpoints += 1

    def poll(self, now: float) -> list[Any]:
        """Run the timers; returns the messages to send now."""
        if self._started is None:
            self.start(now)
        if not self.finished:
            if now - self._last_heartbeat_sent >= 1.0:
                self._last_heartbeat_sent = now
                self._outbox.append(convert.heartbeat())
            self._timers(now)
            self._commands(now)
            self._keepalive(now)
        out, self._outbox = self._outbox, []
        return out

    def stop(self, now: float, interrupted: bool = False, reason: str = "done") -> None:
        """End the flight: hold (or land with --land) and finish; interrupted = Ctrl-C."""
        self._interrupted = self._interrupted or interrupted
        self._end_reason = reason
        if self.finished or self.phase in (Phase.LEAVING, Phase.LANDING, Phase.STOPPING):
            return
        v = self.vehicle
        if v is None or not (v.offboard or self.phase in (Phase.ACTIVE, Phase.ARMING)):
            self._finish(now, EXIT_INTERRUPTED if interrupted else EXIT_OK, None)
            return
        self._set_phase(
            Phase.LEAVING,
            now,
            f"leaving {convert.offboard_label(v.kind)}: "
            f"asking for {'land' if self.s.land else 'hold'}",
        )
        self._clear_commands()
        self._request(self._exit_request(), self._on_leave_ack)

    # --- internals --------------------------------------------------------------------------

    def _event(self, kind: str, text: str) -> None:
        self.events.append(Event(kind, text))

    def note(self, kind: str, text: str) -> None:
        """Queue a message for the user (kind: 'warning', 'info', ...)."""
        self._event(kind, text)

    def _set_phase(self, phase: Phase, now: float, text: str | None = None) -> None:
        self.phase = phase
        self._phase_since = now
        if text:
            self._event("phase", text)

    def _finish(self, now: float, code: int, reason: str | None) -> None:
        if self._interrupted and code in (EXIT_OK, EXIT_REFUSED):
            code = EXIT_INTERRUPTED
        self.exit_code = code
        self.reason = reason
        self._clear_commands()
        self._set_phase(
            Phase.FAILED if code not in (EXIT_OK, EXIT_INTERRUPTED) else Phase.DONE, now
        )
        if reason and code not in (EXIT_OK, EXIT_INTERRUPTED):
            self._event("error", reason)

    def _fail(self, now: float, code: int, reason: str) -> None:
        self._finish(now, code, reason)

    def _failsafe(self, now: float, reason: str) -> None:
        """Stop commanding at once; ask for hold (or land) unless already there; exit 5."""
        self.failsafe = reason
        self.reason = reason
        self._event("error", f"failsafe: {reason}")
        self._clear_commands()
        v = self.vehicle
        self.phase = Phase.STOPPING
        self._phase_since = now
        want = convert.mode_from_params(v.kind or convert.PX4, self._exit_params())
        if not v.armed or v.custom_mode == want or self._is_safe_mode(v):
            self._finish(now, EXIT_FAILSAFE, reason)
            return
        self._event("phase", f"asking for {'land' if self.s.land else 'hold'}")
        self._request(self._exit_request(), lambda r, t: self._finish(t, EXIT_FAILSAFE, reason))

    def _is_safe_mode(self, v: Any) -> bool:
        """Already in a mode that lands or holds by itself (AUTO.* for PX4, LAND/RTL/...)."""
        if v.kind == convert.PX4:
            main, sub = convert.px4_mode(v.custom_mode)
            if self.s.land:
                return main == convert.PX4_MAIN_AUTO and sub in (convert.PX4_SUB_LAND, 9)
            return main == convert.PX4_MAIN_AUTO and sub in (3, 5, 6, 9)
        if self.s.land:
            return v.custom_mode == convert.ARDUPILOT_LAND
        return v.custom_mode in (convert.ARDUPILOT_LOITER, convert.ARDUPILOT_LAND, 6, 17, 21)

    def _exit_params(self) -> tuple[float, float, float]:
        v = self.vehicle
        return convert.hold_mode_params(v.kind or convert.PX4, self.s.land)

    def _exit_request(self) -> convert.CommandLong:
        v = self.vehicle
        params = self._exit_params()
        label = convert.mode_name(v.kind, convert.mode_from_params(v.kind or convert.PX4, params))
        return convert.set_mode(params, f"switch to {label}")

    def _clear_commands(self) -> None:
        self._pending = None
        self._queue.clear()
        self._confirm_deadline = None

    def _request(self, request: convert.CommandLong, on_done: Any) -> None:
        self._queue.append(_Pending(request, on_done))

    def _commands(self, now: float) -> None:
        """Send the next COMMAND_LONG, retry on no ACK, give up after ack_attempts."""
        p = self._pending
        if p is None:
            if not self._queue:
                return
            p = self._pending = self._queue.popleft()
        if p.attempts and now < p.deadline:
            return
        if p.attempts >= self.s.ack_attempts:
            self._pending = None
            p.on_done(None, now)
            return
        v = self.vehicle
        self._outbox.append(p.request.message(v.system_id, v.component_id, p.attempts))
        p.attempts += 1
        p.sent_at = now
        p.deadline = now + self.s.ack_timeout_s
        self.counters.commands_long += 1
        if p.attempts > 1:
            self._event("info", f"no answer to '{p.request.label}', retrying ({p.attempts})")

    def _ack(self, msg: Any, now: float) -> None:
        self.counters.acks += 1
        p = self._pending
        if p is None or msg.command != p.request.command:
            return
        name = convert.MAV_RESULT_NAMES.get(msg.result, str(msg.result))
        self.counters.results[name] = self.counters.results.get(name, 0) + 1
        if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            p.deadline = now + self.s.in_progress_timeout_s
            return
        retry = msg.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if retry and p.attempts < self.s.ack_attempts:
            p.deadline = now + self.s.ack_timeout_s
            return
        self._pending = None
        p.on_done(msg.result, now)

    def _heartbeat(self, now: float) -> None:
        v = self.vehicle
        ph = self.phase
        if ph == Phase.CONNECTING:
            self._connected(now)
        elif ph == Phase.OFFBOARD and v.offboard:
            self._offboard_confirmed(now)
        elif ph == Phase.ARMING:
            if not v.offboard:
                self._fail(
                    now,
                    EXIT_REFUSED,
                    f"the vehicle left {convert.offboard_label(v.kind)} "
                    f"before it was armed (now {v.mode})",
                )
            elif v.armed:
                self._armed(now)
        elif ph == Phase.ACTIVE:
            if not v.armed:
                self._failsafe(now, f"the vehicle disarmed in flight (mode {v.mode})")
            elif not v.offboard:
                self._failsafe(
                    now,
                    f"the vehicle left {convert.offboard_label(v.kind)} (now {v.mode}): a pilot or "
                    "another program took over; not fighting it",
                )
        elif ph == Phase.LEAVING and not v.offboard:
            if self.s.land:
                self._set_phase(Phase.LANDING, now, f"landing ({v.mode})")
            else:
                self._event("phase", f"holding ({v.mode})")
                self._finish(now, EXIT_OK, None)
        elif ph == Phase.LANDING:
            self._check_landed(now)

    def _connected(self, now: float) -> None:
        v = self.vehicle
        arm = "armed" if v.armed else "disarmed"
        self._set_phase(
            Phase.STREAMING,
            now,
            f"connected: {v.autopilot_name} system {v.system_id}, mode {v.mode}, {arm}",
        )
        if v.kind is None:
            self._fail(
                now,
                EXIT_REFUSED,
                f"the autopilot is neither PX4 nor ArduPilot (MAV_AUTOPILOT {v.autopilot}): "
                "its modes are unknown, refusing to fly it",
            )
            return
        if v.offboard and v.armed:
            self._fail(
                now,
                EXIT_REFUSED,
                f"the vehicle is already armed in {v.mode}: another program may be flying "
                "it; refusing to take over (switch it to a hold mode first)",
            )
            return
        if v.kind == convert.ARDUPILOT:
            self._event(
                "warning",
                "ArduPilot: in GUIDED_NOGPS the thrust of SET_ATTITUDE_TARGET is a climb-rate "
                "demand (0.5 = hold altitude) unless GUID_OPTIONS bit 3 (value 8) is set; this "
                "controller sends real normalized thrust, so set GUID_OPTIONS=8 first",
            )
            self._outbox.append(
                convert.param_request_read(v.system_id, v.component_id, "GUID_OPTIONS")
            )
        if self.banner:
            self._outbox.append(convert.statustext(self.banner))
        rate = self.s.control_rate_hz
        for msg_id, name, hz in (
            (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED", rate),
            (mavlink.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", rate),
            (mavlink.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT", self.s.heartbeat_rate_hz),
        ):
            req = convert.set_message_interval(msg_id, hz, name)
            self._request(req, lambda r, t, req=req: self._interval_done(req, r, t))
        self._event("phase", f"streaming setpoints (hover thrust {self.hover_thrust:.3f})")

    def _interval_done(self, req: convert.CommandLong, result: int | None, now: float) -> None:
        if result == mavlink.MAV_RESULT_ACCEPTED:
            return
        if result is None and self._signing_hint():
            self._fail(now, EXIT_REFUSED, self._refusal(req.label, result, ""))
            return
        what = "no answer" if result is None else convert.MAV_RESULT_NAMES.get(result, str(result))
        self._event(
            "warning",
            f"the vehicle did not accept '{req.label}' ({what}); flying with its default rate",
        )

    def _timers(self, now: float) -> None:
        ph = self.phase
        if ph == Phase.CONNECTING:
            self._connecting_timers(now)
            return
        age = self.telemetry_age_s(now)
        if ph == Phase.STREAMING:
            if self._last_sample_at is None:
                if now - self._phase_since > self.s.telemetry_timeout_s:
                    self._fail(
                        now,
                        EXIT_REFUSED,
                        f"no LOCAL_POSITION_NED from the vehicle in "
                        f"{self.s.telemetry_timeout_s:g} s: it needs a local position "
                        "estimate (PX4: EKF2 with a position source; ArduPilot: EKF origin "
                        "set)" + self._signing_hint(),
                    )
                return
            ready = (
                now - self._phase_since >= self.s.setpoint_lead_s
                and age <= self.s.stale_hover_s
                and self._pending is None
                and not self._queue
            )
            if ready:
                self._request_offboard(now)
            return
        if ph in (Phase.OFFBOARD, Phase.ARMING):
            if self._confirm_deadline is not None and now > self._confirm_deadline:
                v = self.vehicle
                what = f"mode {v.mode}" if ph == Phase.OFFBOARD else "disarmed"
                self._fail(
                    now,
                    EXIT_REFUSED,
                    f"the vehicle accepted '{self._confirm_label}' but its heartbeat still "
                    f"reports {what} after {self.s.confirm_timeout_s:g} s",
                )
                return
            if age > self.s.stale_abort_s:
                self._fail(
                    now,
                    EXIT_REFUSED,
                    f"telemetry lost during the {ph.value} step "
                    f"(no LOCAL_POSITION_NED for {age:.1f} s)",
                )
            return
        if ph == Phase.ACTIVE:
            if age > self.s.stale_abort_s:
                self._failsafe(
                    now,
                    f"telemetry lost: no LOCAL_POSITION_NED for {age:.1f} s "
                    "(vehicle gone or link down)",
                )
            return
        if ph == Phase.LEAVING and now - self._phase_since > self.s.leave_timeout_s:
            v = self.vehicle
            self._finish(
                now,
                EXIT_REFUSED,
                f"the vehicle stayed in {v.mode} {self.s.leave_timeout_s:g} s after "
                "being asked to leave; stopped streaming, its offboard-loss failsafe "
                "takes over",
            )
            return
        if ph == Phase.LANDING:
            self._check_landed(now)
            if not self.finished and now - self._phase_since > self.s.land_timeout_s:
                self._finish(
                    now,
                    EXIT_REFUSED,
                    f"not landed {self.s.land_timeout_s:g} s after the land request",
                )

    def _connecting_timers(self, now: float) -> None:
        waited = now - (self._started if self._started is not None else now)
        bad = self._first_bad_signature_at
        if bad is not None and now - bad >= self.s.bad_signature_fail_s:
            self._fail(now, EXIT_REFUSED, self._signature_message())
            return
        if waited > self.s.connect_timeout_s:
            if bad is not None:
                self._fail(now, EXIT_REFUSED, self._signature_message())
                return
            self._fail(
                now,
                EXIT_NO_VEHICLE,
                f"no heartbeat from an autopilot within {self.s.connect_timeout_s:g} s: is "
                "the vehicle running, and sending to this address and port?",
            )

    def _signature_message(self) -> str:
        c = self.counters
        if c.bad_signatures and self.signing:
            return (
                f"refused: {c.bad_signatures} packets from the vehicle carry a signature that "
                "does not match our key: the signing keys differ (check --signing-key / "
                "--signing-passphrase against the vehicle's)"
            )
        return (
            f"refused: {c.unsigned_rejected} unsigned packets from the vehicle were rejected "
            "because a signing key was given; the vehicle does not sign (set up signing on "
            "the vehicle or fly without a key)"
        )

    def _signing_hint(self) -> str:
        v = self.vehicle
        if v is not None and v.signed and not self.signing:
            return (
                "; the vehicle signs its packets and we have no key, so it ignores us: pass "
                "--signing-key or --signing-passphrase"
            )
        return ""

    def _keepalive(self, now: float) -> None:
        """Resend the last setpoint (or a level hover if telemetry is late) at >= 20 Hz."""
        if not self.streaming or now - self._last_setpoint_sent < self.s.keepalive_period_s:
            return
        v = self.vehicle
        obs = self.telemetry.last_observation
        t_s = obs.t_s if obs is not None else 0.0
        age = self.telemetry_age_s(now)
        if self.phase in (Phase.ACTIVE, Phase.LEAVING) and age > self.s.stale_hover_s:
            if not self._stale_warned:
                self._stale_warned = True
                self._event("warning", f"telemetry late ({age:.2f} s): commanding a level hover")
            yaw = float(obs.euler_rad[2]) if obs is not None and obs.euler_rad is not None else 0.0
            msg = convert.level_attitude_target(
                t_s, yaw, self.hover_thrust, v.system_id, v.component_id
            )
            self.counters.stale_hovers += 1
        elif self.controlling and self._last_command is not None:
            msg = convert.set_attitude_target(self._last_command, v.system_id, v.component_id)
            self.counters.keepalive_resends += 1
        elif self.phase in (Phase.LEAVING, Phase.ACTIVE):
            yaw = float(obs.euler_rad[2]) if obs is not None and obs.euler_rad is not None else 0.0
            msg = convert.level_attitude_target(
                t_s, yaw, self.hover_thrust, v.system_id, v.component_id
            )
            self.counters.keepalive_resends += 1
        else:
            msg = convert.set_attitude_target(self.hover(t_s), v.system_id, v.component_id)
            self.counters.keepalive_resends += 1
        self._outbox.append(msg)
        self._setpoint_sent(now)

    # --- the handshake steps -------------------------------------------------------------------

    _confirm_label = ""

    def _request_offboard(self, now: float) -> None:
        v = self.vehicle
        label = convert.offboard_label(v.kind)
        if v.offboard:
            self._set_phase(Phase.OFFBOARD, now, f"offboard: already in {label}")
            self._offboard_confirmed(now)
            return
        self._set_phase(Phase.OFFBOARD, now)
        params = convert.offboard_mode_params(v.kind)
        req = convert.set_mode(params, f"switch to {label}")
        self._confirm_label = req.label

        def done(result: int | None, t: float) -> None:
            if self.phase != Phase.OFFBOARD:
                return  # the heartbeat already showed the switch
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self._confirm_deadline = t + self.s.confirm_timeout_s
                return
            self._fail(t, EXIT_REFUSED, self._refusal(req.label, result, self._offboard_hint()))

        self._request(req, done)

    def _offboard_hint(self) -> str:
        v = self.vehicle
        if v.kind == convert.ARDUPILOT:
            return (
                "check that the copter is ready for GUIDED_NOGPS (pre-arm checks, EKF) and "
                "that SET_ATTITUDE_TARGET reaches it"
            )
        return (
            "PX4 needs a steady SET_ATTITUDE_TARGET stream before OFFBOARD and a valid local "
            "position; check the link rate and COM_RC_IN_MODE / the position estimate"
        )

    def _refusal(self, label: str, result: int | None, hint: str) -> str:
        said = self.telemetry.last_statustext
        tail = f"; the vehicle last said: '{said}'" if said else ""
        if result is None:
            return (
                f"the vehicle did not answer '{label}' after {self.s.ack_attempts} tries: "
                "check the link (and signing)" + self._signing_hint() + tail
            )
        name = convert.MAV_RESULT_NAMES.get(result, str(result))
        return f"the vehicle refused to {label} ({name}): {hint}{tail}"

    def _offboard_confirmed(self, now: float) -> None:
        self._confirm_deadline = None
        v = self.vehicle
        obs = self.telemetry.last_observation
        self.offboard_t_s = obs.t_s if obs is not None else None
        self._event("phase", f"offboard: vehicle in {v.mode}")
        self._set_phase(Phase.ARMING, now)
        if v.armed:
            self._armed(now)
            return
        req = convert.arm_disarm(True)
        self._confirm_label = req.label

        def done(result: int | None, t: float) -> None:
            if self.phase != Phase.ARMING:
                return  # the heartbeat already showed it armed
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self._confirm_deadline = t + self.s.confirm_timeout_s
                return
            self._fail(
                t,
                EXIT_REFUSED,
                self._refusal(
                    "arm",
                    result,
                    "check the pre-arm checks (the vehicle must be landed, healthy "
                    "and in a mode that allows arming)",
                ),
            )

        self._request(req, done)

    def _armed(self, now: float) -> None:
        self._confirm_deadline = None
        self.active_since = now
        self._set_phase(Phase.ACTIVE, now, "armed: the controller is flying")

    def _on_leave_ack(self, result: int | None, now: float) -> None:
        if result == mavlink.MAV_RESULT_ACCEPTED:
            return  # the heartbeat confirms the switch (see _heartbeat)
        v = self.vehicle
        self._finish(
            now,
            EXIT_REFUSED,
            self._refusal(
                self._exit_request().label,
                result,
                f"it stays in {v.mode}; stopped streaming, its offboard-loss failsafe takes over",
            ),
        )

    def _check_landed(self, now: float) -> None:
        v = self.vehicle
        on_ground = v.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        if not v.armed:
            self._finish(now, EXIT_OK, None)
            self._event("phase", "landed and disarmed")
            return
        if on_ground and not self._landing_disarm_sent:
            self._landing_disarm_sent = True

            def done(result: int | None, t: float) -> None:
                if result != mavlink.MAV_RESULT_ACCEPTED:
                    self._finish(
                        t, EXIT_REFUSED, self._refusal("disarm", result, "disarm it by hand")
                    )

            self._request(convert.arm_disarm(False), done)
