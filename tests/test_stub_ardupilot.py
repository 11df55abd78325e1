"""The stub's ArduCopter personality (sitl-stub --autopilot ardupilot), in-process."""

from __future__ import annotations

import math

from test_stub_protocol import acks, command_long, gcs, make_vehicle

from offboard.protocol.dialect import mavlink as M  # noqa: N812
from sitl_stub import autopilot as ap

NAN = math.nan


def arm(v, value: float = 1.0) -> int:
    return acks(v.handle(command_long(400, (value,) + (NAN,) * 6))[0])[0].result


def set_mode(v, mode: int) -> int:
    return acks(v.handle(command_long(176, (1.0, float(mode)) + (NAN,) * 5))[0])[0].result


def sp(thrust: float, mask: int = 128) -> M.MAVLink_message:
    return gcs(M.MAVLink_set_attitude_target_message(0, 1, 1, mask, [1, 0, 0, 0], 0, 0, 0, thrust))


def fly(v, seconds: float, thrust: float | None, every_ms: int = 50) -> None:
    for i in range(round(seconds * 1000)):
        if thrust is not None and i % every_ms == 0:
            v.handle(sp(thrust))
        v.step()


def test_looks_like_arducopter_on_the_wire() -> None:
    v = make_vehicle("ardupilot")
    hb = v.heartbeat()
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0  # STABILIZE
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    for mode, name in ((4, "GUIDED"), (5, "LOITER"), (0, "STABILIZE"), (20, "GUIDED_NOGPS")):
        assert set_mode(v, mode) == ap.ACCEPTED and v.autopilot.mode_name == name
        assert v.heartbeat().custom_mode == mode
    assert set_mode(v, 1) == ap.FAILED  # ACRO: not in the stub (ArduPilot answers FAILED)
    assert set_mode(v, 250) == ap.FAILED
    replies, _ = v.handle(command_long(176, (0.0, 4.0) + (NAN,) * 5))
    assert acks(replies)[0].result == ap.FAILED  # no custom-mode flag


def test_arming_rules() -> None:
    v = make_vehicle("ardupilot")
    assert set_mode(v, 9) == ap.ACCEPTED
    assert arm(v) == ap.FAILED  # LAND is not armable
    assert set_mode(v, 6) == ap.ACCEPTED and arm(v) == ap.FAILED  # nor RTL
    assert set_mode(v, 20) == ap.ACCEPTED and arm(v) == ap.ACCEPTED
    assert v.heartbeat().base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert arm(v, 7.0) == ap.DENIED
    assert arm(v, 0.0) == ap.ACCEPTED and not v.autopilot.armed
    late = make_vehicle(
        "ardupilot", copter=__import__("sitl_stub.ardupilot").ardupilot.CopterParams(prearm_s=5.0)
    )
    assert arm(late) == ap.FAILED  # pre-arm checks not passed
    texts = [t for _, t in late.autopilot.texts] + [
        m.text
        for m in late.handle(command_long(400, (1.0,) + (NAN,) * 6))[0]
        if m.get_type() == "STATUSTEXT"
    ]
    assert any(t.startswith("PreArm") for t in texts)


def test_guid_options_bit_3_thrust_is_thrust_else_climb_rate() -> None:
    """thrust 0.5 with bit 3 clear holds altitude; with bit 3 set it is 0.5 of max thrust (the
    paper's vehicle hovers at about 0.5, so a clearly different value shows the difference)."""
    climb = make_vehicle("ardupilot", process_noise=False, measurement_noise=False)
    assert set_mode(climb, 20) == ap.ACCEPTED and arm(climb) == ap.ACCEPTED
    fly(climb, 2.0, 0.75)  # climb rate: +1.25 m/s
    z1 = float(climb.plant.pos_ned_m[2])
    assert z1 < -1.0
    vz = float(climb.plant.vel_ned_m_s[2])
    assert -1.6 < vz < -0.9
    fly(climb, 2.0, 0.5)  # hold
    assert abs(float(climb.plant.vel_ned_m_s[2])) < 0.2
    thrust = make_vehicle("ardupilot", process_noise=False, measurement_noise=False)
    thrust.autopilot.params.set("GUID_OPTIONS", 8)
    assert set_mode(thrust, 20) == ap.ACCEPTED and arm(thrust) == ap.ACCEPTED
    fly(thrust, 1.0, 0.3)  # real thrust below hover: stays on the ground
    assert thrust.plant.on_ground and thrust.thrust_cmd == 0.3
    fly(thrust, 2.0, 0.9)  # far above hover: accelerates up
    assert float(thrust.plant.vel_ned_m_s[2]) < -2.0


def test_guid_timeout_levels_and_holds_altitude() -> None:
    v = make_vehicle("ardupilot", process_noise=False, measurement_noise=False)
    v.autopilot.params.set("GUID_TIMEOUT", 1.0)
    assert set_mode(v, 20) == ap.ACCEPTED and arm(v) == ap.ACCEPTED
    fly(v, 2.0, 0.75)
    assert v.autopilot.failsafe is None
    fly(v, 3.0, None)  # nothing for 3 s > GUID_TIMEOUT
    a = v.autopilot
    assert (
        a.failsafe == "guid_timeout" and a.counters.failsafes == 1 and a.mode_name == "GUIDED_NOGPS"
    )
    assert abs(float(v.plant.vel_ned_m_s[2])) < 0.3 and not v.plant.on_ground
    fly(v, 0.1, 0.5)
    assert a.failsafe is None


def test_land_lands_and_disarms() -> None:
    v = make_vehicle("ardupilot", process_noise=False, measurement_noise=False)
    assert set_mode(v, 20) == ap.ACCEPTED and arm(v) == ap.ACCEPTED
    fly(v, 2.0, 0.8)
    assert set_mode(v, 9) == ap.ACCEPTED
    fly(v, 15.0, None)
    assert v.plant.on_ground and not v.autopilot.armed
