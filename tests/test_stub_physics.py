"""Physics of the stub vehicle: free fall, hover, allocation (eq. 6/9), saturation, rate loop."""

from __future__ import annotations

import numpy as np
import pytest

from offboard.model import dynamics
from offboard.model.params import VehicleParams
from offboard.model.rotations import quaternion_to_euler
from sitl_stub.flight import RatePID
from sitl_stub.physics import QUAT, ROTOR, Disturbance, Plant, mix_prioritized, quat_to_euler

P = VehicleParams()
DT = 0.001


def hover_rotor_speed(p: VehicleParams = P) -> float:
    return float(np.sqrt(p.mass_kg * p.gravity_m_s2 / (4.0 * p.thrust_coeff_n_s2)))


def test_free_fall_matches_gravity_and_drag() -> None:
    """Rotors stopped: v_d(t) = (m g / K)(1 - exp(-K t / m)) exactly (eq. 3 with drag)."""
    pl = Plant(P, pos_ned_m=np.array([0.0, 0.0, -100.0]))
    for _ in range(1000):
        pl.step(DT, np.zeros(4), Disturbance.none())
    k_over_m = P.drag_n_s_m[2] / P.mass_kg
    v_expected = P.gravity_m_s2 / k_over_m * (1.0 - np.exp(-k_over_m * 1.0))
    z_expected = -100.0 + P.gravity_m_s2 / k_over_m * (1.0 - (1.0 - np.exp(-k_over_m)) / k_over_m)
    assert pl.vel_ned_m_s[2] == pytest.approx(v_expected, rel=1e-6)
    assert pl.pos_ned_m[2] == pytest.approx(z_expected, rel=1e-6)
    assert np.allclose(pl.vel_ned_m_s[:2], 0.0) and np.allclose(pl.euler_rad, 0.0)


def test_hover_speed_holds_still() -> None:
    pl = Plant(P, pos_ned_m=np.array([0.0, 0.0, -5.0]))
    s = hover_rotor_speed()
    pl.s[ROTOR] = s
    for _ in range(2000):
        pl.step(DT, np.full(4, s), Disturbance.none())
    assert np.allclose(pl.pos_ned_m, [0.0, 0.0, -5.0], atol=1e-9)
    assert np.allclose(pl.vel_ned_m_s, 0.0, atol=1e-9)
    assert P.hover_thrust == pytest.approx(4 * P.thrust_coeff_n_s2 * s**2 / P.max_thrust_n)


def test_ground_stops_the_fall_and_lands() -> None:
    pl = Plant(P, pos_ned_m=np.array([0.0, 0.0, -0.5]))
    for _ in range(2000):
        pl.step(DT, np.zeros(4), Disturbance.none())
    assert pl.on_ground and pl.pos_ned_m[2] == 0.0 and np.allclose(pl.vel_ned_m_s, 0.0)
    # more than hover thrust lifts it off again
    s = 1.1 * hover_rotor_speed()
    for _ in range(500):
        pl.step(DT, np.full(4, s), Disturbance.none())
    assert not pl.on_ground and pl.pos_ned_m[2] < -0.01


def test_mixer_inverts_the_allocation() -> None:
    """Eq. 9 inverts eq. 6: wrench(mix(w)) == w for reachable wrenches (ours and the model's)."""
    rng = np.random.default_rng(0)
    s2 = rng.uniform(0.1, 0.9, size=(200, 4)) * P.max_rotor_speed_rad_s**2
    w = dynamics.wrench(s2, P)
    assert np.allclose(dynamics.mix(w, P), s2, rtol=1e-9)
    for row, s2_row in zip(w, s2, strict=True):
        assert np.allclose(mix_prioritized(row, P), s2_row, rtol=1e-9)
    assert np.allclose(P.allocation @ P.allocation_inv, np.eye(4), atol=1e-12)


def test_rotor_saturation() -> None:
    s2_max = P.max_rotor_speed_rad_s**2
    # full thrust: every rotor at s_max, the normalized thrust 1.0 is max_thrust_n
    full = mix_prioritized(np.array([P.max_thrust_n, 0.0, 0.0, 0.0]), P)
    assert np.allclose(full, s2_max)
    assert dynamics.wrench(full.reshape(1, 4), P)[0, 0] == pytest.approx(P.max_thrust_n)
    # impossible demands stay inside [0, s_max^2]; thrust keeps priority over yaw
    rng = np.random.default_rng(1)
    for _ in range(200):
        w = np.array([rng.uniform(0, 2) * P.max_thrust_n, *rng.normal(0, 2, 3)])
        s2 = mix_prioritized(w, P)
        assert np.all(s2 >= 0.0) and np.all(s2 <= s2_max * (1 + 1e-12))
    hover_f = P.mass_kg * P.gravity_m_s2
    s2 = mix_prioritized(np.array([hover_f, 0.0, 0.0, 5.0]), P)  # absurd yaw torque
    assert dynamics.wrench(s2.reshape(1, 4), P)[0, 0] == pytest.approx(hover_f)
    # the plant never spins a rotor past s_max, whatever it is told
    pl = Plant(P, pos_ned_m=np.array([0.0, 0.0, -50.0]))
    for _ in range(200):
        pl.step(DT, np.array([5e3, -1e3, 2e3, 1e9]), Disturbance.none())
    assert np.all(pl.s[ROTOR] >= 0.0) and np.all(pl.s[ROTOR] <= P.max_rotor_speed_rad_s)


def test_motor_time_constant() -> None:
    pl = Plant(P, pos_ned_m=np.array([0.0, 0.0, -50.0]))
    tau = P.motor_time_constant_s
    for _ in range(round(tau / DT)):
        pl.step(DT, np.full(4, 800.0), Disturbance.none())
    assert pl.s[ROTOR][0] == pytest.approx(800.0 * (1 - np.exp(-1.0)), rel=1e-4)


def test_derivative_matches_the_model_equations() -> None:
    """The stub's fast derivative is eq. 3/4 of offboard.model.dynamics, wind included."""
    rng = np.random.default_rng(2)
    pl = Plant(P)
    for _ in range(50):
        s = rng.normal(size=17)
        s[QUAT] /= np.linalg.norm(s[QUAT])
        s[ROTOR] = rng.uniform(0, P.max_rotor_speed_rad_s, 4)
        wind = rng.normal(size=3)
        ds = pl.derivative(s, s[ROTOR], Disturbance(wind, np.zeros(3), np.zeros(3)))
        euler = quaternion_to_euler(s[QUAT].reshape(1, 4))
        x = np.concatenate([s[0:3], s[3:6] - wind, euler[0], s[10:13]]).reshape(1, 12)
        w = dynamics.wrench((s[ROTOR] ** 2).reshape(1, 4), P)
        accel, ang = dynamics.accelerations(x, w[:, 0], w[:, 1:], P)
        assert np.allclose(ds[3:6], accel[0], atol=1e-9)
        assert np.allclose(ds[10:13], ang[0], atol=1e-9)
        assert np.allclose(quat_to_euler(s[QUAT]), euler[0])


def test_rate_loop_is_close_to_the_models_first_order_lag() -> None:
    """Commanded body rates are tracked like omega' = (omega_cmd - omega) / tau."""
    pl = Plant(P, pos_ned_m=np.array([0.0, 0.0, -50.0]))
    pl.s[ROTOR] = hover_rotor_speed()
    pid = RatePID(P)
    cmd = np.array([0.2, -0.2, 0.0])
    got = []
    for _ in range(300):
        torque = pid.torque(cmd, pl.s[10:13], DT)
        s2 = mix_prioritized(np.array([P.mass_kg * P.gravity_m_s2, *torque]), P)
        pl.step(DT, np.sqrt(s2), Disturbance.none())
        got.append(pl.rates_frd_rad_s)
    got = np.array(got)
    t = np.arange(1, 301) * DT
    ideal = 0.2 * (1.0 - np.exp(-t / P.rate_time_constant_s))
    assert np.max(np.abs(got[:, 0] - ideal)) < 0.03  # within 15 % of the step
    assert np.max(np.abs(got[:, 1] + ideal)) < 0.03
    assert got[-1, 0] == pytest.approx(0.2, abs=0.01)


def test_quaternion_attitude_survives_a_flip() -> None:
    """No Euler singularity: a sustained pitch rate through 90 degrees stays finite."""
    pl = Plant(P, pos_ned_m=np.array([0.0, 0.0, -500.0]))
    pl.s[10:13] = [0.0, 3.0, 0.0]
    for _ in range(1500):
        pl.step(DT, np.full(4, 600.0), Disturbance.none())
    assert np.all(np.isfinite(pl.s))
    assert np.linalg.norm(pl.s[QUAT]) == pytest.approx(1.0)
