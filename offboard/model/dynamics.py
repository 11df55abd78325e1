"""The paper's quadcopter dynamics (eq. 2-15) on batched arrays.

State ``x`` has shape (M, 12): position NED m, velocity NED m/s, Euler angles (roll, pitch, yaw)
rad, body rates FRD (p, q, r) rad/s. Input ``u`` has shape (M, 4): what SET_ATTITUDE_TARGET
carries, collective thrust normalized 0..1 and commanded body rates FRD rad/s. A single vehicle
is M = 1.

Rotor layout in body FRD that makes eq. 7 hold as printed: rotor 1 aft (-x), 2 right (+y),
3 forward (+x), 4 left (-y); rotors 1 and 3 turn so that their drag torque is -z (up), 2 and 4 +z.
"""

from __future__ import annotations

import numpy as np

from offboard.model.params import VehicleParams
from offboard.model.rotations import PITCH_LIMIT_RAD, euler_rates

NX = 12
NU = 4
POS = slice(0, 3)
VEL = slice(3, 6)
ATT = slice(6, 9)
RATE = slice(9, 12)


def mix(wrench_cmd: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Eq. 9 with rotor saturation: wrench (M, 4) [F N, torque N m] -> s^2 (M, 4) in [0, s_max^2]."""
    return _mix_t(np.ascontiguousarray(wrench_cmd.T), _consts(p)).T


def wrench(s2: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Eq. 6: rotor speeds squared (M, 4) (rad/s)^2 -> wrench (M, 4) [F N, tau_x, tau_y, tau_z N m]."""
    return s2 @ p.allocation.T


def rate_loop_torque(rates: np.ndarray, rates_cmd: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Torque demand (M, 3) N m of the modelled inner rate loop.

    It cancels the gyroscopic and drag terms of eq. 4 so that, unsaturated, the body rates follow
    the command with a first-order lag: d(omega)/dt = (omega_cmd - omega) / tau.
    """
    c = _consts(p)
    rt = np.ascontiguousarray(rates.T)
    return ((rates_cmd.T - rt) * c.j_over_tau + _damping_t(rt, c)).T


def command_wrench(x: np.ndarray, u: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Wrench (M, 4) the rotors actually produce for input u (M, 4): rate loop, eq. 9, eq. 6."""
    c = _consts(p)
    xt = np.ascontiguousarray(x.T)
    w, _ = _command_wrench_t(xt, np.ascontiguousarray(u.T), c)
    return w.T


def accelerations(
    x: np.ndarray, thrust_n: np.ndarray, torque_n_m: np.ndarray, p: VehicleParams
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3 and 4 in NED/FRD: (accel NED (M, 3) m/s^2, angular accel FRD (M, 3) rad/s^2).

    thrust_n (M,) acts along body -z; torque_n_m (M, 3) is the rotor torque T of eq. 4.
    """
    c = _consts(p)
    xt = np.ascontiguousarray(x.T)
    s, co = np.sin(xt[ATT]), np.cos(xt[ATT])
    accel = _linear_accel_t(xt, s, co, np.asarray(thrust_n) * c.inv_m, c)
    ang = (np.asarray(torque_n_m).T - _damping_t(xt[RATE], c)) * c.inv_j
    return accel.T, ang.T


def state_derivative(
    x: np.ndarray, thrust_n: np.ndarray, torque_n_m: np.ndarray, p: VehicleParams
) -> np.ndarray:
    """Continuous-time dx/dt (M, 12) for a given rotor wrench (for fine-step integrators)."""
    accel, ang = accelerations(x, thrust_n, torque_n_m, p)
    dx = np.empty_like(x)
    dx[:, POS] = x[:, VEL]
    dx[:, VEL] = accel
    dx[:, ATT] = euler_rates(x[:, ATT], x[:, RATE])
    dx[:, RATE] = ang
    return dx


def step(
    x: np.ndarray,
    u: np.ndarray,
    p: VehicleParams,
    dt_s: float,
    noise: np.ndarray | None = None,
) -> np.ndarray:
    """One step of the discrete state equation (eq. 13-15) for any batch size M.

    x (M, 12), u (M, 4) -> x_next (M, 12). ``noise`` (M, 6) is the system noise xi of eq. 15,
    added to the accelerations [a NED m/s^2, alpha FRD rad/s^2] and so entering through Gamma
    (eq. 14). Position and attitude get the second-order Taylor term dt^2/2; the Euler angles
    follow the exact ZYX kinematics, of which the paper's theta' = omega is the small-angle case.

    The result is a transposed view of a (12, M) buffer: chained calls then need no copies.
    """
    xt = np.ascontiguousarray(x.T)
    ut = np.ascontiguousarray(u.T)
    nt = None if noise is None else np.ascontiguousarray(noise.T)
    return _step_t(xt, ut, _consts(p), float(dt_s), nt).T


class _Consts:
    """Per-parameter constants shaped (3, 1) to broadcast over component-major (3, M) rows."""

    def __init__(self, p: VehicleParams) -> None:
        col = lambda v: np.asarray(v, dtype=float).reshape(-1, 1)  # noqa: E731
        j = np.asarray(p.inertia_kg_m2, dtype=float)
        self.fmax = p.max_thrust_n
        self.inv_m = 1.0 / p.mass_kg
        self.g = p.gravity_m_s2
        self.drag_over_m = col(p.drag_n_s_m) / p.mass_kg
        self.ke = col(p.rot_drag_n_m_s)
        self.inv_j = 1.0 / col(j)
        self.j_over_tau = col(j) / p.rate_time_constant_s
        self.gyro = col([j[2] - j[1], j[0] - j[2], j[1] - j[0]])
        self.a = p.allocation
        self.a_inv = p.allocation_inv
        self.s2_max = p.max_rotor_speed_rad_s**2


_CONSTS: dict[VehicleParams, _Consts] = {}


def _consts(p: VehicleParams) -> _Consts:
    c = _CONSTS.get(p)
    if c is None:
        c = _CONSTS[p] = _Consts(p)
    return c


def _damping_t(rt: np.ndarray, c: _Consts) -> np.ndarray:
    """omega x J omega + Ke omega (eq. 4), rows (3, M) -> (3, M) N m."""
    out = np.empty_like(rt)
    np.multiply(rt[1], rt[2], out=out[0])
    np.multiply(rt[2], rt[0], out=out[1])
    np.multiply(rt[0], rt[1], out=out[2])
    out *= c.gyro
    out += c.ke * rt
    return out


def _mix_t(wt: np.ndarray, c: _Consts) -> np.ndarray:
    s2 = c.a_inv @ wt
    np.maximum(s2, 0.0, out=s2)
    np.minimum(s2, c.s2_max, out=s2)
    return s2


def _command_wrench_t(xt: np.ndarray, ut: np.ndarray, c: _Consts) -> tuple[np.ndarray, np.ndarray]:
    """Rate loop + eq. 9 + eq. 6 on rows: -> (wrench (4, M), damping (3, M))."""
    rt = xt[RATE]
    damp = _damping_t(rt, c)
    demand = np.empty_like(ut)
    np.multiply(ut[0], c.fmax, out=demand[0])
    np.subtract(ut[1:], rt, out=demand[1:])
    demand[1:] *= c.j_over_tau
    demand[1:] += damp
    return c.a @ _mix_t(demand, c), damp


def _linear_accel_t(
    xt: np.ndarray, s: np.ndarray, co: np.ndarray, f: np.ndarray, c: _Consts
) -> np.ndarray:
    """Eq. 3 on rows: specific thrust f (M,) m/s^2 along body -z -> accel NED (3, M)."""
    # Body z axis in NED is the third column of R (eq. 1).
    spcr = s[1] * co[0]
    accel = np.empty_like(s)
    np.multiply(co[2], spcr, out=accel[0])
    accel[0] += s[2] * s[0]
    np.multiply(s[2], spcr, out=accel[1])
    accel[1] -= co[2] * s[0]
    np.multiply(co[1], co[0], out=accel[2])
    accel *= -f
    accel[2] += c.g
    accel -= c.drag_over_m * xt[VEL]
    return accel


def _step_t(
    xt: np.ndarray, ut: np.ndarray, c: _Consts, dt: float, nt: np.ndarray | None
) -> np.ndarray:
    att = xt[ATT]
    rt = xt[RATE]
    s = np.sin(att)
    co = np.cos(att)
    w, damp = _command_wrench_t(xt, ut, c)
    accel = _linear_accel_t(xt, s, co, w[0] * c.inv_m, c)
    ang = w[1:] - damp
    ang *= c.inv_j
    if nt is not None:
        accel += nt[:3]
        ang += nt[3:]
    h = 0.5 * dt * dt
    out = np.empty_like(xt)
    # Position, velocity, rates: eq. 15 as printed.
    np.multiply(accel, h, out=out[POS])
    out[POS] += xt[POS]
    out[POS] += dt * xt[VEL]
    np.multiply(accel, dt, out=out[VEL])
    out[VEL] += xt[VEL]
    np.multiply(ang, dt, out=out[RATE])
    out[RATE] += rt
    # Attitude: the increment dt*omega + dt^2/2*alpha mapped through the ZYX kinematics W(theta).
    inc = ang * h
    inc += dt * rt
    a = inc[1] * s[0] + inc[2] * co[0]
    np.multiply(a, s[1] / co[1], out=out[6])
    out[6] += inc[0]
    np.multiply(inc[1], co[0], out=out[7])
    out[7] -= inc[2] * s[0]
    np.divide(a, co[1], out=out[8])
    out[ATT] += att
    np.minimum(out[7], PITCH_LIMIT_RAD, out=out[7])
    np.maximum(out[7], -PITCH_LIMIT_RAD, out=out[7])
    return out


def hover_state(pos_ned_m: np.ndarray | None = None, yaw_rad: float = 0.0) -> np.ndarray:
    """A state (1, 12) at rest, level, at pos_ned_m (default the origin)."""
    x = np.zeros((1, NX))
    if pos_ned_m is not None:
        x[0, POS] = pos_ned_m
    x[0, 8] = yaw_rad
    return x


def hover_input(p: VehicleParams, m: int = 1) -> np.ndarray:
    """Input (m, 4) that holds hover: hover thrust, zero rates."""
    u = np.zeros((m, NU))
    u[:, 0] = p.hover_thrust
    return u
