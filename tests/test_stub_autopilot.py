"""The stub's commander logic without I/O, and the vehicle on its simulated clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.model import dynamics
from offboard.model.params import VehicleParams
from sitl_stub import autopilot as ap
from sitl_stub.mavlink import mavlink2
from sitl_stub.vehicle import Vehicle, VehicleOptions

NAN = math.nan
ARM = ap.CMD_COMPONENT_ARM_DISARM
SET_MODE = ap.CMD_DO_SET_MODE


def params(*p: float) -> tuple[float, ...]:
    return tuple(p) + (0.0,) * (7 - len(p))


def rates_sp(t_us: int, thrust: float = 0.5) -> ap.Setpoint:
    return ap.Setpoint(t_us, thrust, 128, rates_frd_rad_s=np.zeros(3))


def stream(a: ap.Autopilot, t0_us: int, t1_us: int, every_us: int = 50_000) -> None:
    for t in range(t0_us, t1_us + 1, every_us):
        a.update(t, True, np.zeros(3), 0.0)
        a.on_setpoint(rates_sp(t))


def test_mode_encoding_and_flags() -> None:
    a = ap.Autopilot()
    assert a.custom_mode == (4 << 16) | (3 << 24) and a.mode_name == "AUTO.LOITER"
    assert a.base_mode & ap.FLAG_CUSTOM and not a.base_mode & ap.FLAG_ARMED
    assert a.system_status == ap.STATE_STANDBY
    assert ap.custom_mode(6) == 393216


def test_offboard_needs_a_live_stream() -> None:
    a = ap.Autopilot()
    a.update(0, True, np.zeros(3), 0.0)
    assert a.on_command(SET_MODE, params(1, 6), 0) == ap.TEMPORARILY_REJECTED
    a.on_setpoint(rates_sp(0))  # one setpoint is not a stream
    assert a.on_command(SET_MODE, params(1, 6), 10_000) == ap.TEMPORARILY_REJECTED
    stream(a, 50_000, 1_000_000)
    assert a.on_command(SET_MODE, params(1, 6), 1_000_000) == ap.ACCEPTED
    assert a.mode_name == "OFFBOARD" and a.custom_mode == 6 << 16


def test_stream_slower_than_2_hz_is_not_proof_of_life() -> None:
    a = ap.Autopilot()
    stream(a, 0, 3_000_000, every_us=600_000)
    assert a.on_command(SET_MODE, params(1, 6), 3_000_000) == ap.TEMPORARILY_REJECTED


def test_arming_rules() -> None:
    a = ap.Autopilot()
    a.update(0, True, np.zeros(3), 0.0)
    assert a.on_command(ARM, params(1), 0) == ap.ACCEPTED and a.armed
    assert a.base_mode & ap.FLAG_ARMED and a.system_status == ap.STATE_ACTIVE
    assert a.on_command(ARM, params(1), 0) == ap.ACCEPTED  # already armed
    a.update(1000, False, np.array([0, 0, -2.0]), 0.0)  # in the air
    assert a.on_command(ARM, params(0), 1000) == ap.DENIED and a.armed
    assert a.on_command(ARM, params(0, 21196), 1000) == ap.ACCEPTED and not a.armed  # forced
    assert a.on_command(ARM, params(1), 1000) == ap.DENIED  # not while flying
    a.update(2000, True, np.zeros(3), 0.0)
    assert a.on_command(ARM, params(7), 2000) == ap.DENIED  # neither arm nor disarm
    assert a.on_command(ARM, params(NAN), 2000) == ap.DENIED
    assert a.on_command(SET_MODE, params(1, 1), 2000) == ap.DENIED  # MANUAL without RC
    assert a.on_command(SET_MODE, params(1, 4, 4), 2000) == ap.DENIED  # AUTO.MISSION
    assert a.on_command(SET_MODE, params(0, 6), 2000) == ap.DENIED  # no custom flag
    assert a.on_command(12345, params(), 2000) is None  # not the commander's


def test_offboard_loss_failsafe_hold_then_land_and_disarm() -> None:
    a = ap.Autopilot(ap.AutopilotParams(failsafe_hold_s=2.0))
    stream(a, 0, 1_000_000)
    assert a.on_command(ARM, params(1), 1_000_000) == ap.ACCEPTED
    assert a.on_command(SET_MODE, params(1, 6), 1_000_000) == ap.ACCEPTED
    pos = np.array([1.0, 2.0, -3.0])
    a.update(1_000_000, False, pos, 0.5)
    last = 1_000_000
    t = last
    while a.failsafe is None:
        t += 1000
        a.update(t, False, pos, 0.5)
    assert t - last == pytest.approx(1_000_000, abs=1000)
    assert a.failsafe == "hold" and a.mode_name == "AUTO.LOITER"
    assert a.system_status == ap.STATE_CRITICAL and a.counters.failsafes == 1
    d = a.demand()
    assert d.kind == "hold" and np.allclose(d.pos_sp_ned_m, pos) and d.yaw_sp_rad == 0.5
    a.update(t + 1_999_000, False, pos, 0.5)
    assert a.failsafe == "hold"
    a.update(t + 2_000_000, False, pos, 0.5)
    assert a.failsafe == "land" and a.mode_name == "AUTO.LAND" and a.demand().kind == "land"
    a.update(t + 3_000_000, True, pos, 0.5)
    assert a.armed
    a.update(t + 3_500_000, True, pos, 0.5)
    assert not a.armed and a.failsafe is None and a.system_status == ap.STATE_STANDBY


def test_setpoints_count_as_applied_only_in_offboard_armed() -> None:
    a = ap.Autopilot()
    stream(a, 0, 1_000_000)
    assert a.counters.setpoints_applied == 0 and a.counters.setpoints_valid == 21
    a.on_command(SET_MODE, params(1, 6), 1_000_000)
    a.on_command(ARM, params(1), 1_000_000)
    a.on_setpoint(rates_sp(1_010_000, 0.7))
    assert a.counters.setpoints_applied == 1
    d = a.demand()
    assert d.kind == "rates" and d.thrust == 0.7


# ---- the vehicle on its simulated clock (no sockets) ----------------------------------------
def make_vehicle(**kw: object) -> Vehicle:
    ss = np.random.SeedSequence(5).spawn(2)
    return Vehicle(VehicleOptions(**kw), np.random.default_rng(ss[0]), np.random.default_rng(ss[1]))


def from_gcs(msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
    """As if decoded from sysid 255 / compid 190."""
    msg._header = mavlink2.MAVLink_header(msg.get_msgId(), srcSystem=255, srcComponent=190)
    return msg


def sp_msg(
    thrust: float,
    mask: int = 128,
    q: list[float] | None = None,
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> mavlink2.MAVLink_message:
    return from_gcs(
        mavlink2.MAVLink_set_attitude_target_message(
            0, 1, 1, mask, q or [1.0, 0.0, 0.0, 0.0], *rates, thrust
        )
    )


def cmd_msg(command: int, *p: float) -> mavlink2.MAVLink_message:
    return from_gcs(mavlink2.MAVLink_command_long_message(1, 1, command, 0, *params(*p)))


def run(
    v: Vehicle,
    seconds: float,
    thrust: float | None = None,
    mask: int = 128,
    q: list[float] | None = None,
) -> None:
    for i in range(round(seconds * 1000)):
        if thrust is not None and i % 20 == 0:
            assert v.handle(sp_msg(thrust, mask, q))[1] is None
        v.step()


def test_vehicle_attitude_setpoint_flies_and_failsafe_lands() -> None:
    p = VehicleParams()
    v = make_vehicle(autopilot=ap.AutopilotParams(failsafe_hold_s=1.0))
    v.start()
    run(v, 1.0, 0.0)
    assert v.handle(cmd_msg(ARM, 1))[0][0].result == ap.ACCEPTED
    assert v.handle(cmd_msg(SET_MODE, 1, 6))[0][0].result == ap.ACCEPTED
    run(v, 2.0, 0.62)
    assert v.plant.pos_ned_m[2] < -1.0
    # an attitude setpoint: 5 degrees of roll (rates ignored)
    half = np.radians(5.0) / 2
    q = [math.cos(half), math.sin(half), 0.0, 0.0]
    run(v, 3.0, p.hover_thrust / math.cos(2 * half), mask=7, q=q)
    assert v.plant.euler_rad[0] == pytest.approx(np.radians(5.0), abs=np.radians(0.5))
    assert v.plant.vel_ned_m_s[1] > 0.05  # rolled right: drifting east
    # silence: failsafe, hold, land, disarm on the ground
    run(v, 1.1)
    assert v.autopilot.failsafe == "hold"
    run(v, 10.0)
    assert not v.autopilot.armed and v.plant.on_ground and v.autopilot.mode_name == "AUTO.LAND"


def test_vehicle_rejects_bad_setpoints_without_applying_them() -> None:
    v = make_vehicle()
    v.start()
    cases = {
        "non_finite": sp_msg(NAN),
        "thrust_out_of_range": sp_msg(1.5),
        "thrust_ignored": sp_msg(0.5, mask=128 | 64),
        "bad_quaternion": sp_msg(0.5, mask=7, q=[0.0, 0.0, 0.0, 0.0]),
        "other_target": from_gcs(
            mavlink2.MAVLink_set_attitude_target_message(0, 2, 1, 128, [1.0, 0, 0, 0], 0, 0, 0, 0.5)
        ),
    }
    inf_rates = sp_msg(0.5, rates=(math.inf, 0.0, 0.0))
    for reason, msg in cases.items():
        assert v.handle(msg) == ([], reason)
    assert v.handle(inf_rates)[1] == "non_finite"
    assert v.autopilot.counters.setpoints_valid == 0 and v.autopilot.last_setpoint is None
    replies, reason = v.handle(cmd_msg(SET_MODE, 1, NAN))
    assert reason == "non_finite" and replies[0].result == ap.DENIED
    replies, reason = v.handle(cmd_msg(31337))
    assert reason is None and replies[0].result == ap.UNSUPPORTED


def test_the_controllers_model_is_a_fair_approximation_of_the_stub() -> None:
    """Same thrust + body-rate inputs for 3 s: offboard.model.dynamics.step (the controller's
    predictor at 100 Hz) and the stub (1 kHz RK4, motor lag, rate PID) stay close."""
    p = VehicleParams()
    v = make_vehicle(process_noise=False, measurement_noise=False)
    v.start()
    v.plant.s[2] = -10.0  # in the air, rotors at hover
    v.plant.on_ground = False
    v.plant.s[13:17] = math.sqrt(p.mass_kg * p.gravity_m_s2 / (4 * p.thrust_coeff_n_s2))
    v.step()
    assert v.handle(cmd_msg(ARM, 1))[0][0].result == ap.DENIED  # not in the air...
    assert v.handle(cmd_msg(ARM, 1, 21196))[0][0].result == ap.ACCEPTED  # ...unless forced
    for _ in range(60):  # holding (AUTO.LOITER) while the setpoint stream starts
        v.handle(sp_msg(p.hover_thrust))
        for _ in range(10):
            v.step()
    assert abs(v.plant.pos_ned_m[2] + 10.0) < 0.1
    assert v.handle(cmd_msg(SET_MODE, 1, 6))[0][0].result == ap.ACCEPTED
    x = v.plant.state12().reshape(1, 12)
    n = 300
    k = np.arange(n)
    u = np.zeros((n, 4))
    u[:, 0] = p.hover_thrust + 0.05 * np.sin(k / 30)
    u[:, 1] = 0.3 * np.sin(k / 40)
    u[:, 2] = 0.3 * np.sin(k / 31)
    model, stub = [], []
    for i in range(n):
        v.handle(sp_msg(u[i, 0], rates=(u[i, 1], u[i, 2], 0.0)))
        for _ in range(10):
            v.step()
        x = dynamics.step(x, u[i : i + 1], p, 0.01)
        model.append(x[0].copy())
        stub.append(v.plant.state12())
    model_a, stub_a = np.array(model), np.array(stub)
    assert np.abs(model_a[:, :3] - stub_a[:, :3]).max() < 0.3  # m
    assert np.degrees(np.abs(model_a[:, 6:8] - stub_a[:, 6:8]).max()) < 1.0  # roll, pitch
    assert np.abs(model_a[:, 9:11] - stub_a[:, 9:11]).max() < 0.1  # rad/s
    assert np.ptp(stub_a[:, 6]) > np.radians(5)  # and it did move
