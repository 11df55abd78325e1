"""Session additions for real autopilots: the hover parameter read, ArduPilot's pre-arm wait."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_link_session import Clock, Vehicle, commands, drive

from offboard.flight.outcome import EXIT_REFUSED, Level, exit_code, reason_text
from offboard.link.session import SYS_STATUS_PREARM_CHECK, Phase, Session, SessionSettings

COPTER = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


def _param_value(v: Vehicle, name: str, value: float):
    return v.wire(
        mavlink.MAVLink_param_value_message(
            name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0
        )
    )


def _sys_status(v: Vehicle, prearm: bool):
    health = SYS_STATUS_PREARM_CHECK if prearm else 0
    return v.wire(
        mavlink.MAVLink_sys_status_message(
            SYS_STATUS_PREARM_CHECK,
            SYS_STATUS_PREARM_CHECK,
            health,
            500,
            12000,
            -1,
            -1,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    )


def test_hover_parameter_is_asked_for_and_reported() -> None:
    s, v, clock = Session(0.5), Vehicle(), Clock()
    s.start(0.0)
    sent = drive(s, v, clock, 0.2)
    asked = [m for m in sent if m.get_type() == "PARAM_REQUEST_READ"]
    assert [m.param_id for m in asked] == ["MPC_THR_HOVER"]
    s.receive(_param_value(v, "MPC_THR_HOVER", 0.5), clock.now)
    clock.poll(s)
    assert s.vehicle_hover_thrust == 0.5
    assert any("MPC_THR_HOVER = 0.500" in t for t in clock.lines(Level.PHASE))
    # Only the first answer counts; nonsense values are not a hover thrust.
    s.receive(_param_value(v, "MPC_THR_HOVER", 0.7), clock.now)
    assert s.vehicle_hover_thrust == 0.5
    s2, v2, c2 = Session(0.5), Vehicle(), Clock()
    s2.start(0.0)
    drive(s2, v2, c2, 0.2)
    s2.receive(_param_value(v2, "MPC_THR_HOVER", 1.5), c2.now)
    assert s2.vehicle_hover_thrust is None


def test_ardupilot_asks_for_mot_thst_hover() -> None:
    s, v, clock = Session(0.37), Vehicle(COPTER), Clock()
    s.start(0.0)
    sent = drive(s, v, clock, 0.2)
    names = {m.param_id for m in sent if m.get_type() == "PARAM_REQUEST_READ"}
    assert "MOT_THST_HOVER" in names


def _copter_until(s: Session, v: Vehicle, clock: Clock, seconds: float, prearm: bool) -> list:
    """SYS_STATUS first (ArduPilot sends it from boot, before it has a position), then 2 Hz."""
    sent = []
    end = clock.now + seconds
    while clock.now < end and not s.finished:
        s.receive(_sys_status(v, prearm), clock.now)
        sent += drive(s, v, clock, 0.5)
    return sent


def test_ardupilot_waits_for_prearm_then_flies() -> None:
    s, v, clock = Session(0.37), Vehicle(COPTER), Clock()
    s.start(0.0)
    sent = _copter_until(s, v, clock, 12.0, prearm=False)
    assert s.phase == Phase.PREARM
    assert not commands(sent, mavlink.MAV_CMD_DO_SET_MODE)  # no mode switch yet
    assert any(m.get_type() == "SET_ATTITUDE_TARGET" for m in sent)  # the hover stream runs
    waiting = [t for t in clock.lines(Level.PHASE) if t.startswith("still waiting")]
    assert len(waiting) == 2 and "pre-arm checks (SYS_STATUS)" in waiting[0]
    sent = _copter_until(s, v, clock, 4.0, prearm=True)
    assert s.phase == Phase.ACTIVE
    assert [(c.param1, c.param2) for c in commands(sent, mavlink.MAV_CMD_DO_SET_MODE)] == [
        (1.0, 20.0)
    ]
    assert any(t.startswith("pre-arm checks passed") for t in clock.lines(Level.PHASE))


def test_ardupilot_prearm_timeout_is_a_one_line_refusal() -> None:
    s = Session(0.37, SessionSettings(prearm_timeout_s=3.0))
    v, clock = Vehicle(COPTER), Clock()
    s.start(0.0)
    _copter_until(s, v, clock, 6.0, prearm=False)
    assert s.finished and exit_code(s.outcome) == EXIT_REFUSED
    text = reason_text(s) or ""
    assert "pre-arm checks did not pass within 3 s" in text and "\n" not in text
