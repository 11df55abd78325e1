"""The model (eq. 2-15) against known answers: hover, free fall, torque-free rotation, batching."""

from __future__ import annotations

import dataclasses

import numpy as np

from offboard.model import dynamics
from offboard.model.params import VehicleParams
from offboard.model.rotations import (
    PITCH_LIMIT_RAD,
    euler_to_quaternion,
    quaternion_to_euler,
    rotation_matrix,
    sincos,
)

P = VehicleParams()
DT = 0.01


def test_hover_thrust_holds_equilibrium() -> None:
    x = dynamics.hover_state(np.array([1.0, -2.0, -5.0]))
    u = dynamics.hover_input(P)
    for _ in range(1000):
        x = dynamics.step(x, u, P, DT)
    # Exact balance up to rounding: 10 s of steps may only accumulate float error.
    np.testing.assert_allclose(x[0, :3], [1.0, -2.0, -5.0], atol=1e-9)
    np.testing.assert_allclose(x[0, 3:], 0.0, atol=1e-9)
    assert abs(P.hover_thrust - 0.5) < 1e-3  # b and s_max chosen for thrust-to-weight 2


def _free_fall(dt: float, t_end: float) -> np.ndarray:
    x = dynamics.hover_state()
    u = np.zeros((1, 4))
    for _ in range(round(t_end / dt)):
        x = dynamics.step(x, u, P, dt)
    return x[0]


def test_free_fall_with_linear_drag_matches_closed_form() -> None:
    # Zero thrust, no rotation: m dv/dt = m g - K v (eq. 3, NED). v(t) = v_inf (1 - e^(-t/T)),
    # z(t) = v_inf (t - T (1 - e^(-t/T))) with T = m / K, v_inf = m g / K.
    t = 2.0
    tc = P.mass_kg / P.drag_n_s_m[2]
    v_inf = P.mass_kg * P.gravity_m_s2 / P.drag_n_s_m[2]
    v = v_inf * (1 - np.exp(-t / tc))
    z = v_inf * (t - tc * (1 - np.exp(-t / tc)))
    errors = []
    for dt in (0.01, 0.005):
        x = _free_fall(dt, t)
        np.testing.assert_allclose(x[[0, 1, 3, 4]], 0.0, atol=1e-12)
        errors.append((abs(x[5] - v), abs(x[2] - z)))
    # Eq. 15 updates v with an explicit step, so its error is first order in dt: about
    # dt / (2 T) of the transient, 0.3 % of z at dt = 0.01 s, and halving dt halves it.
    assert errors[0][0] < 2e-3 * v and errors[0][1] < 5e-3 * z
    for e_coarse, e_fine in zip(errors[0], errors[1], strict=True):
        assert 1.7 < e_coarse / e_fine < 2.3


def _rk4(x: np.ndarray, p: VehicleParams, h: float) -> np.ndarray:
    zero_f = np.zeros(1)
    zero_t = np.zeros((1, 3))

    def f(s: np.ndarray) -> np.ndarray:
        return dynamics.state_derivative(s, zero_f, zero_t, p)

    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_torque_free_rotation_conserves_angular_momentum_and_energy() -> None:
    # Eq. 4 with T = 0, Ke = 0 and an asymmetric inertia: the world-frame angular momentum
    # R J omega and the kinetic energy are invariants of the exact solution.
    p = dataclasses.replace(P, inertia_kg_m2=(5e-3, 7e-3, 11e-3), rot_drag_n_m_s=(0.0, 0.0, 0.0))
    j = np.asarray(p.inertia_kg_m2)
    x = dynamics.hover_state()
    x[0, 6:9] = [0.1, -0.2, 0.3]
    x[0, 9:12] = [0.3, 0.05, 0.2]  # near the stable major axis: pitch stays far from 90 deg

    def invariants(s: np.ndarray) -> tuple[np.ndarray, float]:
        w = s[0, 9:12]
        return rotation_matrix(s[:, 6:9])[0] @ (j * w), 0.5 * float(w @ (j * w))

    l0, e0 = invariants(x)
    for _ in range(2000):
        x = _rk4(x, p, 1e-3)
    l1, e1 = invariants(x)
    # RK4 at 1 ms over 2 s: truncation error ~1e-12 relative; 1e-8 is far below any
    # sign or frame error in eq. 4 (which would change L at first order).
    np.testing.assert_allclose(l1, l0, rtol=1e-8, atol=1e-12)
    assert abs(e1 - e0) < 1e-8 * e0
    assert not np.allclose(x[0, 9:12], [0.3, 0.05, 0.2])  # the rates did precess


def test_batched_step_equals_loop_of_single_steps() -> None:
    rng = np.random.default_rng(3)
    m = 7
    x = rng.normal(0, 0.3, (m, 12))
    u = np.column_stack([rng.uniform(0, 1, m), rng.normal(0, 0.3, (m, 3))])
    noise = rng.normal(0, 1, (m, 6))
    batched = dynamics.step(x, u, P, DT, noise)
    for i in range(m):
        single = dynamics.step(x[i : i + 1], u[i : i + 1], P, DT, noise[i : i + 1])
        np.testing.assert_allclose(batched[i], single[0], rtol=0, atol=1e-14)


def test_allocation_eq9_inverts_eq6_and_saturates() -> None:
    rng = np.random.default_rng(4)
    s2 = rng.uniform(0.1, 0.9, (5, 4)) * P.max_rotor_speed_rad_s**2
    w = dynamics.wrench(s2, P)
    np.testing.assert_allclose(dynamics.mix(w, P), s2, rtol=1e-10)
    # An infeasible demand (more thrust than four rotors give, or negative) is clipped.
    big = np.array([[2 * P.max_thrust_n, 0, 0, 0], [-1.0, 0, 0, 0]])
    clipped = dynamics.mix(big, P)
    assert np.all(clipped[0] == P.max_rotor_speed_rad_s**2)
    assert np.all(clipped[1] == 0.0)


def test_eq7_signs_in_frd_rotor_layout() -> None:
    # Rotor 4 (left, -y) alone rolls right (+x torque in FRD); rotor 3 (front) pitches nose up.
    s2 = np.zeros((2, 4))
    s2[0, 3] = 1e5
    s2[1, 2] = 1e5
    w = dynamics.wrench(s2, P)
    assert w[0, 1] > 0 and w[1, 2] > 0


def test_rate_loop_is_first_order_and_saturates_at_sustainable_rate() -> None:
    x = dynamics.hover_state()
    u = dynamics.hover_input(P)
    u[0, 1] = 0.2
    rates = []
    for _ in range(20):
        x = dynamics.step(x, u, P, DT)
        rates.append(x[0, 9])
    k = np.arange(1, 21)
    expected = 0.2 * (1 - np.exp(-k * DT / P.rate_time_constant_s))
    np.testing.assert_allclose(rates, expected, atol=1e-12)
    # A command beyond what the rotors can hold against Ke settles at tau_max / Ke.
    u[0, 1] = 5.0
    for _ in range(200):
        x = dynamics.step(x, u, P, DT)
    tau_max = P.arm_length_m * P.mass_kg * P.gravity_m_s2 / 2  # rotors 2 and 4 share mg / 2
    assert abs(x[0, 9] - tau_max / P.rot_drag_n_m_s[0]) < 0.02


def test_positive_pitch_rate_noses_up_and_accelerates_south() -> None:
    x = dynamics.hover_state()
    u = dynamics.hover_input(P)
    u[0, 2] = 0.3
    for _ in range(100):
        x = dynamics.step(x, u, P, DT)
    assert x[0, 7] > 0.05  # pitch up
    assert x[0, 3] < 0  # velocity north negative


def test_step_stays_finite_for_coarse_steps() -> None:
    # The exact drag update keeps coarse prediction steps stable (explicit Euler diverges at
    # dt > 2 I / Ke = 0.0103 s with the paper's Ke).
    x = dynamics.hover_state()
    u = np.array([[0.7, 3.0, -3.0, 1.0]])
    for _ in range(100):
        x = dynamics.step(x, u, P, 0.2)
    assert np.all(np.isfinite(x))


def test_quaternion_round_trip() -> None:
    rng = np.random.default_rng(5)
    e = np.column_stack(
        [rng.uniform(-3, 3, 20), rng.uniform(-1.4, 1.4, 20), rng.uniform(-3, 3, 20)]
    )
    np.testing.assert_allclose(quaternion_to_euler(euler_to_quaternion(e)), e, atol=1e-12)


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| in units in the last place, via the ordered integer image of the floats."""
    ia, ib = a.view(np.int64), b.view(np.int64)
    lo = np.int64(-(2**63))
    ia = np.where(ia < 0, lo - ia, ia)
    ib = np.where(ib < 0, lo - ib, ib)
    return np.abs(ia - ib)


def test_model_sincos_is_within_one_ulp_of_libm() -> None:
    """The step's polynomial sin/cos against libm's (np.sin, np.cos) over the angles flown and
    beyond: a dense grid and random angles up to 100 rad, and the pitch limit itself."""
    rng = np.random.default_rng(11)
    special = [0.0, 1e-300, PITCH_LIMIT_RAD, -PITCH_LIMIT_RAD, np.pi, 0.5 * np.pi]
    x = np.concatenate([np.linspace(-4.0, 4.0, 400_001), rng.uniform(-100.0, 100.0, 200_000)])
    x = np.concatenate([x, special])
    s, c = sincos(x)
    assert _ulps(s, np.sin(x)).max() <= 1
    assert _ulps(c, np.cos(x)).max() <= 1
    # Zero keeps its sign; a non-finite angle gives NaN, as libm's.
    s0, c0 = sincos(np.array([-0.0]))
    assert np.signbit(s0[0]) and c0[0] == 1.0
    with np.errstate(invalid="ignore"):
        s_bad, c_bad = sincos(np.array([np.nan, np.inf, -np.inf]))
    assert np.isnan(s_bad).all() and np.isnan(c_bad).all()


def test_pitch_clamp_holds_with_the_model_sincos() -> None:
    """A pitch rate held at the limit stops the pitch at +-PITCH_LIMIT_RAD, finite yaw and roll."""
    x = dynamics.hover_state()
    x[0, 7] = PITCH_LIMIT_RAD - 1e-4
    x[0, 10] = 2.0
    for _ in range(20):
        x = dynamics.step(x, np.array([[0.5, 0.0, 2.0, 0.0]]), P, DT)
    assert x[0, 7] == PITCH_LIMIT_RAD
    assert np.all(np.isfinite(x))
