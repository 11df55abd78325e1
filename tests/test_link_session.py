"""The sans-I/O session: handshake, ACK retries, keep-alive, failsafes, the way out."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.flight.outcome import (
    EXIT_FAILSAFE,
    EXIT_INTERRUPTED,
    EXIT_NO_VEHICLE,
    EXIT_OK,
    EXIT_REFUSED,
    Level,
    exit_code,
    failsafe_text,
    reason_text,
    render,
)
from offboard.interfaces import Command
from offboard.link import convert
from offboard.link.session import Phase, Session, SessionSettings

OFFBOARD = convert.px4_custom_mode(6)
POSCTL = convert.px4_custom_mode(3)
LOITER = convert.px4_custom_mode(4, 3)
LAND = convert.px4_custom_mode(4, 6)
ARMED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
DISARMED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class Vehicle:
    """Encodes messages as a vehicle (sysid 1, compid 1) and decodes them as we receive them."""

    def __init__(self, autopilot: int = mavlink.MAV_AUTOPILOT_PX4, sysid: int = 1) -> None:
        self.tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx = mavlink.MAVLink(None)
        self.autopilot = autopilot
        self.custom_mode = POSCTL if autopilot == mavlink.MAV_AUTOPILOT_PX4 else 0
        self.base_mode = DISARMED
        self.t_ms = 1000

    def wire(self, msg):
        return self.rx.parse_buffer(msg.pack(self.tx))[0]

    def heartbeat(self):
        return self.wire(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR,
                self.autopilot,
                self.base_mode,
                self.custom_mode,
                mavlink.MAV_STATE_STANDBY,
                3,
            )
        )

    def position(self, dt_ms: int = 10):
        self.t_ms += dt_ms
        return self.wire(
            mavlink.MAVLink_local_position_ned_message(self.t_ms, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
        )

    def attitude(self):
        return self.wire(mavlink.MAVLink_attitude_message(self.t_ms, 0.01, 0.02, 0.5, 0, 0, 0))

    def ack(self, command: int, result: int = mavlink.MAV_RESULT_ACCEPTED):
        return self.wire(mavlink.MAVLink_command_ack_message(command, result, 0, 0, 245, 191))

    def landed(self, state: int):
        return self.wire(mavlink.MAVLink_extended_sys_state_message(0, state))


def commands(out, command: int | None = None):
    return [
        m
        for m in out
        if m.get_type() == "COMMAND_LONG" and (command is None or m.command == command)
    ]


def setpoints(out):
    return [m for m in out if m.get_type() == "SET_ATTITUDE_TARGET"]


class Clock:
    """The test's time, and every event the session told, in order."""

    def __init__(self) -> None:
        self.now = 0.0
        self.events: list = []

    def poll(self, session: Session, now: float | None = None) -> list:
        """session.poll: keeps the events, returns the messages."""
        out = session.poll(self.now if now is None else now)
        self.events += out.events
        return out.messages

    def lines(self, level: Level) -> list[str]:
        """The texts the user would see at this level."""
        rendered = (render(e) for e in self.events)
        return [line.text for line in rendered if line is not None and line.level == level]


def react(session: Session, obs, now: float, thrust: float = 0.6) -> None:
    """What fly does with a new sample: the session answers it, else the controller does."""
    if obs is not None and not session.answer(obs, now) and session.controlling:
        session.command(Command(obs.t_s, thrust, np.zeros(3)), now)


def drive(
    session: Session,
    vehicle: Vehicle,
    clock: Clock,
    seconds: float,
    *,
    telemetry: bool = True,
    ack: bool = True,
    result: int = mavlink.MAV_RESULT_ACCEPTED,
    on_command=None,
) -> list:
    """Run the session for `seconds` at 100 Hz; the vehicle ACKs commands and obeys modes."""
    sent = []
    end = clock.now + seconds
    while clock.now < end - 1e-9 and not session.finished:
        clock.now = round(clock.now + 0.01, 6)
        incoming = []
        if telemetry:
            incoming += [vehicle.attitude(), vehicle.position()]
        if round(clock.now * 100) % 10 == 0:
            incoming.append(vehicle.heartbeat())
        for msg in incoming:
            react(session, session.receive(msg, clock.now), clock.now)
        out = clock.poll(session)
        sent += out
        for c in commands(out):
            if on_command is not None:
                on_command(c)
            if not ack:
                continue
            r = result if c.command == mavlink.MAV_CMD_DO_SET_MODE else mavlink.MAV_RESULT_ACCEPTED
            session.receive(vehicle.ack(c.command, r), clock.now)
            if r == mavlink.MAV_RESULT_ACCEPTED:
                obey(vehicle, c)
    return sent


def obey(vehicle: Vehicle, c) -> None:
    if c.command == mavlink.MAV_CMD_DO_SET_MODE:
        if vehicle.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            vehicle.custom_mode = convert.px4_custom_mode(int(c.param2), int(c.param3))
        else:
            vehicle.custom_mode = int(c.param2)
    elif c.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        vehicle.base_mode = ARMED if c.param1 == 1 else DISARMED


def flying(settings: SessionSettings | None = None, autopilot=mavlink.MAV_AUTOPILOT_PX4):
    s = Session(0.5, settings or SessionSettings())
    v = Vehicle(autopilot)
    clock = Clock()
    s.start(0.0)
    sent = drive(s, v, clock, 3.0)
    return s, v, clock, sent


def test_handshake_order_and_parameters():
    s, _v, clock, sent = flying()
    assert s.phase == Phase.ACTIVE and s.controlling
    kinds = [(m.get_type(), getattr(m, "command", None)) for m in sent]
    assert kinds[0] == ("HEARTBEAT", None)
    hb = sent[0]
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    intervals = commands(sent, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
    by_id = {int(c.param1): c.param2 for c in intervals}
    assert by_id[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(10000)
    assert by_id[mavlink.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(10000)
    mode = commands(sent, mavlink.MAV_CMD_DO_SET_MODE)
    assert [(c.param1, c.param2) for c in mode] == [(1.0, 6.0)]
    arm = commands(sent, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert [c.param1 for c in arm] == [1.0]
    # at least one second of setpoints (type_mask 128, thrust set) before the mode switch
    i_mode = next(i for i, m in enumerate(sent) if m is mode[0])
    before = setpoints(sent[:i_mode])
    assert len(before) >= 90
    assert all(m.type_mask == 128 and m.thrust == pytest.approx(0.5) for m in before)
    assert list(before[0].q) == [1.0, 0.0, 0.0, 0.0]
    phases = [text.split(":")[0] for text in clock.lines(Level.PHASE)]
    assert phases[:2] == ["connected", "streaming setpoints (hover thrust 0.500)"]
    assert "offboard" in phases and "armed" in phases
    assert s.offboard_t_s is not None


def test_connect_timeout():
    s = Session(0.5, SessionSettings(connect_timeout_s=2.0))
    s.start(0.0)
    out = s.poll(0.0).messages
    assert [m.get_type() for m in out] == ["HEARTBEAT"]
    s.poll(1.9)
    assert not s.finished
    s.poll(2.1)
    assert s.finished and exit_code(s.outcome) == EXIT_NO_VEHICLE
    assert "no heartbeat" in reason_text(s)


def test_ground_station_heartbeat_is_not_an_autopilot():
    s = Session(0.5)
    s.start(0.0)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = mavlink.MAVLink(None).parse_buffer(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
        ).pack(gcs)
    )[0]
    s.receive(msg, 0.1)
    assert s.phase == Phase.CONNECTING


@pytest.mark.parametrize("result", [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED])
def test_offboard_refused_in_plain_words(result):
    s = Session(0.5)
    v = Vehicle()
    clock = Clock()
    s.start(0.0)
    drive(s, v, clock, 5.0, result=result)
    assert exit_code(s.outcome) == EXIT_REFUSED
    assert "refused to switch to OFFBOARD" in reason_text(s)
    assert convert.MAV_RESULT_NAMES[result] in reason_text(s)


def test_no_ack_retries_then_fails():
    s = Session(0.5, SessionSettings(ack_attempts=3))
    v = Vehicle()
    clock = Clock()
    s.start(0.0)
    sent = drive(s, v, clock, 10.0, ack=False)
    assert exit_code(s.outcome) == EXIT_REFUSED
    assert "did not answer" in reason_text(s) and "switch to OFFBOARD" in reason_text(s)
    mode = commands(sent, mavlink.MAV_CMD_DO_SET_MODE)
    assert len(mode) == 3 and [c.confirmation for c in mode] == [0, 1, 2]
    # message intervals unanswered are only warnings
    assert any("default rate" in text for text in clock.lines(Level.WARNING))


def test_mode_ack_without_heartbeat_confirmation_fails():
    s = Session(0.5, SessionSettings(confirm_timeout_s=1.0))
    v = Vehicle()  # ACKs every command but never changes its mode
    clock = Clock()
    s.start(0.0)
    while clock.now < 5.0 and not s.finished:
        clock.now = round(clock.now + 0.01, 6)
        beat = (v.heartbeat(),) if round(clock.now * 100) % 10 == 0 else ()
        for msg in (v.attitude(), v.position(), *beat):
            s.receive(msg, clock.now)
        for c in commands(clock.poll(s)):
            s.receive(v.ack(c.command), clock.now)
    assert exit_code(s.outcome) == EXIT_REFUSED
    assert "heartbeat still reports mode POSCTL" in reason_text(s)


def test_temporarily_rejected_is_retried():
    s = Session(0.5)
    v = Vehicle()
    clock = Clock()
    s.start(0.0)
    answers = [mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_ACCEPTED]
    seen = []

    def on_command(c):
        if c.command == mavlink.MAV_CMD_DO_SET_MODE:
            seen.append(c)

    # first DO_SET_MODE: temporarily rejected (answered by hand), then accepted
    end = 4.0
    while clock.now < end and not s.finished and s.phase != Phase.ACTIVE:
        clock.now = round(clock.now + 0.01, 6)
        beat = (v.heartbeat(),) if round(clock.now * 100) % 10 == 0 else ()
        for msg in (v.attitude(), v.position(), *beat):
            s.receive(msg, clock.now)
        for c in commands(clock.poll(s)):
            r = mavlink.MAV_RESULT_ACCEPTED
            if c.command == mavlink.MAV_CMD_DO_SET_MODE:
                r = answers.pop(0)
                seen.append(c)
            s.receive(v.ack(c.command, r), clock.now)
            if r == mavlink.MAV_RESULT_ACCEPTED:
                obey(v, c)
    assert len(seen) == 2
    assert s.phase == Phase.ACTIVE


def test_keepalive_never_below_20_hz_and_stale_hover():
    s, v, clock, _ = flying()
    # telemetry stops: the stream goes on (resends, then a level hover after 0.3 s)
    sent = drive(s, v, clock, 0.9, telemetry=False)
    sp = setpoints(sent)
    assert len(sp) >= 0.9 * 20
    late = [m for m in sp if m.type_mask == convert.TYPE_MASK_ATTITUDE]
    assert late, "no level hover after 0.3 s without telemetry"
    assert all(m.thrust == pytest.approx(0.5) for m in late)
    q = np.array(late[-1].q)
    assert q[1] == pytest.approx(0.0) and q[2] == pytest.approx(0.0)  # level, yaw kept
    assert 2 * np.arctan2(q[3], q[0]) == pytest.approx(0.5, abs=1e-6)
    assert any("telemetry late" in text for text in clock.lines(Level.WARNING))
    assert s.phase == Phase.ACTIVE


def test_telemetry_lost_failsafe_holds_and_exits_5():
    s, v, clock, _ = flying()
    sent = drive(s, v, clock, 2.0, telemetry=False)
    assert exit_code(s.outcome) == EXIT_FAILSAFE
    assert "telemetry lost" in failsafe_text(s.failsafe)
    hold = commands(sent, mavlink.MAV_CMD_DO_SET_MODE)
    assert [(c.param2, c.param3) for c in hold] == [(4.0, 3.0)]  # AUTO.LOITER
    # no setpoint after the failsafe fired
    i = next(i for i, m in enumerate(sent) if m is hold[0])
    assert not setpoints(sent[i:])


def test_left_offboard_stops_commanding_at_once_and_fails_safe_on_a_second_heartbeat():
    s, v, clock, _ = flying()
    v.custom_mode = POSCTL  # a pilot took over
    doubt_s = SessionSettings().contradiction_confirm_s
    sent_after = []
    failed_at = None
    for _ in range(50):
        clock.now = round(clock.now + 0.01, 6)
        for msg in (v.heartbeat(), v.attitude(), v.position()):
            obs = s.receive(msg, clock.now)
            if obs is not None:
                assert not s.controlling  # the controller stops at the first HEARTBEAT
                s.answer(obs, clock.now)
        if failed_at is None and s.failsafe is not None:
            failed_at = clock.now
        out = clock.poll(s)
        if failed_at is not None:
            sent_after += out
        for c in commands(out):
            s.receive(v.ack(c.command), clock.now)
    assert s.counters.doubted_heartbeats == 1
    # the failsafe only when a second HEARTBEAT, contradiction_confirm_s later, confirms it
    assert failed_at is not None and abs(failed_at - (3.01 + doubt_s)) < 1e-6
    assert not setpoints(sent_after)
    assert exit_code(s.outcome) == EXIT_FAILSAFE
    assert "left OFFBOARD (now POSCTL)" in failsafe_text(s.failsafe)


def test_one_stale_heartbeat_does_not_end_the_flight():
    """A link that delivers an older HEARTBEAT (disarmed, or before the mode switch) after a
    newer one: believed only when a second one says so too, with none agreeing in between."""
    s, v, clock, _ = flying()
    for stale in (DISARMED, None):
        if stale is None:
            v.custom_mode, mode = POSCTL, v.custom_mode
        else:
            v.base_mode = stale
        assert s.receive(v.heartbeat(), clock.now) is None  # the stale one
        if stale is None:
            v.custom_mode = mode
        else:
            v.base_mode = ARMED
        drive(s, v, clock, 1.0)  # newer ones agree again
        assert s.controlling and s.outcome is None
    assert s.counters.doubted_heartbeats == 2
    v.base_mode = DISARMED  # now the vehicle really disarms
    drive(s, v, clock, 1.0)
    assert exit_code(s.outcome) == EXIT_FAILSAFE
    assert "disarmed" in failsafe_text(s.failsafe)


def test_left_offboard_into_hold_sends_no_mode_request():
    s, v, clock, _ = flying()
    v.custom_mode = LOITER
    assert s.receive(v.heartbeat(), clock.now) is None
    assert s.outcome is None  # doubted until a second HEARTBEAT confirms it
    later = clock.now + SessionSettings().contradiction_confirm_s
    assert s.receive(v.heartbeat(), later) is None
    assert exit_code(s.outcome) == EXIT_FAILSAFE
    assert not commands(clock.poll(s, later + 0.01))


def test_stop_holds_and_exits_0():
    s, v, clock, _ = flying()
    s.stop(clock.now)
    assert s.phase == Phase.LEAVING
    sent = drive(s, v, clock, 2.0)
    assert exit_code(s.outcome) == EXIT_OK and s.failsafe is None
    assert v.custom_mode == LOITER
    assert all(m.type_mask == convert.TYPE_MASK_ATTITUDE for m in setpoints(sent))


def test_interrupt_exits_130():
    s, v, clock, _ = flying()
    s.stop(clock.now, interrupted=True)
    drive(s, v, clock, 2.0)
    assert exit_code(s.outcome) == EXIT_INTERRUPTED
    assert v.custom_mode == LOITER


def test_interrupt_before_the_vehicle_answers():
    s = Session(0.5)
    s.start(0.0)
    s.stop(0.5, interrupted=True)
    assert s.finished and exit_code(s.outcome) == EXIT_INTERRUPTED


def test_land_then_disarm():
    s, v, clock, _ = flying(SessionSettings(land=True))
    s.stop(clock.now)
    drive(s, v, clock, 1.0)
    assert s.phase == Phase.LANDING and v.custom_mode == LAND
    s.receive(v.landed(mavlink.MAV_LANDED_STATE_ON_GROUND), clock.now)
    sent = drive(s, v, clock, 1.0)
    assert [c.param1 for c in commands(sent, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)] == [0.0]
    assert exit_code(s.outcome) == EXIT_OK


@pytest.mark.parametrize("lockstep", [False, True])
def test_a_lockstep_vehicle_has_its_samples_answered_while_it_lands(lockstep: bool):
    s, v, clock, _ = flying(SessionSettings(land=True, lockstep=lockstep))
    s.stop(clock.now)
    drive(s, v, clock, 1.0)
    assert s.phase == Phase.LANDING
    sent = drive(s, v, clock, 0.5)  # 50 samples, no keep-alive stream any more
    setpoints = [m for m in sent if m.get_type() == "SET_ATTITUDE_TARGET"]
    if not lockstep:
        assert setpoints == []
        return
    assert [m.time_boot_ms for m in setpoints] == list(range(v.t_ms - 490, v.t_ms + 1, 10))
    assert all(m.thrust == pytest.approx(0.5) for m in setpoints)  # a level hover, ignored in LAND
    s.receive(v.landed(mavlink.MAV_LANDED_STATE_ON_GROUND), clock.now)
    drive(s, v, clock, 1.0)
    assert exit_code(s.outcome) == EXIT_OK


def test_ardupilot_guided_nogps_with_thrust_warning():
    s, _v, clock, sent = flying(autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert s.phase == Phase.ACTIVE
    mode = commands(sent, mavlink.MAV_CMD_DO_SET_MODE)
    assert [(c.param1, c.param2) for c in mode] == [(1.0, 20.0)]
    warnings = " ".join(clock.lines(Level.WARNING))
    assert "GUID_OPTIONS" in warnings and "climb" in warnings
    assert any(m.get_type() == "PARAM_REQUEST_READ" for m in sent)


def test_already_armed_in_offboard_is_refused():
    s = Session(0.5)
    v = Vehicle()
    v.custom_mode, v.base_mode = OFFBOARD, ARMED
    s.start(0.0)
    s.receive(v.heartbeat(), 0.1)
    assert exit_code(s.outcome) == EXIT_REFUSED and "already armed" in reason_text(s)


def test_bad_signatures_are_refused_early():
    s = Session(0.5, SessionSettings(connect_timeout_s=10.0), signing=True)
    s.start(0.0)
    signed_wrong = mavlink.MAVLink_bad_data(bytearray([0xFD, 9, 1] + [0] * 30), "Invalid signature")
    for i in range(40):
        s.receive(signed_wrong, 0.1 * i)
        s.poll(0.1 * i)
    assert exit_code(s.outcome) == EXIT_REFUSED
    assert "signing keys differ" in reason_text(s)


def test_messages_of_other_systems_are_ignored():
    s, _v, clock, _ = flying()
    other = Vehicle(sysid=7)
    other.custom_mode = POSCTL
    s.receive(other.heartbeat(), clock.now)
    assert s.phase == Phase.ACTIVE
    assert s.receive(other.position(), clock.now) is None


# --- fuzz: any message sequence, any timing: no exception, only sendable setpoints --------------

_floats = st.floats(allow_nan=True, allow_infinity=True, width=32)
_modes = st.sampled_from([OFFBOARD, POSCTL, LOITER, LAND, 20, 0, 5])
_events = st.one_of(
    st.tuples(
        st.just("hb"),
        _modes,
        st.sampled_from([ARMED, DISARMED]),
        st.sampled_from([mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA]),
    ),
    st.tuples(st.just("pos"), st.integers(0, 2**32 - 1), _floats, _floats, _floats),
    st.tuples(st.just("att"), st.integers(0, 2**32 - 1), _floats, _floats, _floats),
    st.tuples(st.just("ack"), st.sampled_from([176, 400, 511, 1]), st.integers(0, 6)),
    st.tuples(st.just("landed"), st.integers(0, 4)),
    st.tuples(st.just("tick"), st.floats(0.0, 2.0)),
    st.tuples(st.just("stop"), st.booleans()),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_events, max_size=60), st.booleans())
def test_fuzzed_sessions_never_raise_and_send_only_finite_setpoints(events, land):
    s = Session(0.5, SessionSettings(land=land))
    v = Vehicle()
    now = 0.0
    s.start(now)
    out = []
    for ev in events:
        kind = ev[0]
        msg = None
        if kind == "hb":
            v.custom_mode, v.base_mode, v.autopilot = ev[1], ev[2], ev[3]
            msg = v.heartbeat()
        elif kind == "pos":
            msg = v.wire(
                mavlink.MAVLink_local_position_ned_message(ev[1], ev[2], ev[3], ev[4], 0, 0, 0)
            )
        elif kind == "att":
            msg = v.wire(mavlink.MAVLink_attitude_message(ev[1], ev[2], ev[3], ev[4], 0, 0, 0))
        elif kind == "ack":
            msg = v.ack(ev[1], ev[2])
        elif kind == "landed":
            msg = v.landed(ev[1])
        elif kind == "tick":
            now += ev[1]
        elif kind == "stop":
            s.stop(now, interrupted=ev[1])
        if msg is not None:
            react(s, s.receive(msg, now), now, thrust=0.5)
        output = s.poll(now)
        out += output.messages
        for e in output.events:
            render(e)  # every event can be worded
    for m in setpoints(out):
        assert np.isfinite(m.thrust) and 0.0 <= m.thrust <= 1.0
        assert np.all(np.isfinite(m.q)) and np.isfinite(m.body_roll_rate)
    if s.finished:
        assert exit_code(s.outcome) is not None


def test_a_keepalive_never_claims_a_sample_the_controller_has_not_answered():
    """The controller's first step runs in a worker thread while the keep-alive goes on: a
    keep-alive bearing the newest sample's time would be read back (offboard.link.tlog's
    pair_samples) as the answer to that sample, and replay would skip the sample the controller
    did step on (seen on ArduCopter SITL under load)."""
    s, v, clock = Session(0.5), Vehicle(), Clock()
    s.start(0.0)
    answered_ms = 0  # the newest sample that got a setpoint of its own
    kept: list = []
    while clock.now < 5.0 and not s.finished:
        clock.now = round(clock.now + 0.01, 6)
        incoming = [v.attitude(), v.position()]
        if round(clock.now * 100) % 10 == 0:
            incoming.append(v.heartbeat())
        for msg in incoming:
            obs = s.receive(msg, clock.now)
            if obs is not None and s.answer(obs, clock.now):
                answered_ms = round(obs.t_s * 1000)
        out = clock.poll(s)  # in ACTIVE the controller never answers: it is still stepping
        if s.phase == Phase.ACTIVE:
            kept += [(m.time_boot_ms, answered_ms) for m in setpoints(out)]
        for c in commands(out):
            s.receive(v.ack(c.command), clock.now)
            obey(v, c)
    assert s.phase == Phase.ACTIVE and len(kept) > 50
    assert all(t_ms == last_ms for t_ms, last_ms in kept), kept[:5]
