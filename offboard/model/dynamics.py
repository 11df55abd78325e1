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
from offboard.model.rotations import PITCH_LIMIT_RAD, euler_rates, sincos

NX = 12
NU = 4
POS = slice(0, 3)
VEL = slice(3, 6)
ATT = slice(6, 9)
RATE = slice(9, 12)


def mix(wrench_cmd: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Eq. 9 with rotor saturation: wrench (M, 4) [F N, torque N m] -> s^2 (M, 4), [0, s_max^2]."""
    return _mix_t(np.ascontiguousarray(wrench_cmd.T), _consts(p)).T


def wrench(s2: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Eq. 6: rotor speeds squared (M, 4) (rad/s)^2 -> wrench (M, 4) [F N, tau_xyz N m]."""
    return s2 @ p.allocation.T


def accelerations(
    x: np.ndarray, thrust_n: np.ndarray, torque_n_m: np.ndarray, p: VehicleParams
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3 and 4 in NED/FRD: (accel NED (M, 3) m/s^2, angular accel FRD (M, 3) rad/s^2).

    thrust_n (M,) acts along body -z; torque_n_m (M, 3) is the rotor torque T of eq. 4.
    """
    c = _consts(p)
    xt = np.ascontiguousarray(x.T)
    s, co = np.sin(xt[ATT]), np.cos(xt[ATT])
    accel = _linear_accel_t(xt, s, co, np.asarray(thrust_n) * -c.inv_m, c)
    ang = (np.asarray(torque_n_m).T - _gyroscopic_t(xt[RATE], c) - c.ke * xt[RATE]) * c.inv_j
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
    (eq. 14). Position and velocity follow eq. 15 as printed. The body rates integrate the linear
    drag -Ke omega of eq. 4 exactly over the step (with the paper's Ke = 1, Ke/I = 195 1/s puts the
    explicit step at its stability limit at dt = 0.01 s); unsaturated they follow the first-order
    rate loop exactly. The attitude advances by dt times the mean of the old and new rates (the
    paper's dt*omega + dt^2/2*alpha) through the exact ZYX kinematics, of which the paper's
    theta' = omega is the small-angle case.

    The result is a transposed view of a (12, M) buffer: chained calls then need no copies.
    """
    xt = np.ascontiguousarray(x.T)
    ut = np.ascontiguousarray(u.T)
    nt = None if noise is None else np.ascontiguousarray(noise.T)
    c = _consts(p)
    return _step_t(xt, ut, c, _step_consts(c, float(dt_s)), float(dt_s), nt).T


BACKENDS = ("numba", "numpy")
"""Array backends of the particle step: the compiled kernel (``offboard.model.kernel``) and this
module's numpy code, its readable reference; the two agree within rounding
(tests/reference_tolerance.py), and the kernel's states are the same bits on every CPU."""


TRIGS = ("libm", "poly")
"""The sin/cos of the step: libm's (``np.sin``/``np.cos``; the truth, the filter, the paper
planner) or ``rotations.sincos``, a polynomial within 1 ulp of libm's that the kernel vectorizes
(the improved planner's rollouts, where 40 steps per control step make it count)."""


class Stepper:
    """``step`` for one vehicle and step size on component-major arrays, for hot loops.

    ``stepper(xt, ut, nt)`` takes xt (12, M), ut (4, M) and noise nt (6, M), (6, 1) or None, all
    C-contiguous, and returns the next state (12, M); ``step`` is this on transposed views.
    backend "numba" runs the compiled kernel (imported here, on first use), "numpy" this module;
    trig (TRIGS) picks the sin/cos, the same in both backends.
    """

    def __init__(
        self, p: VehicleParams, dt_s: float, backend: str = "numpy", trig: str = "libm"
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        if trig not in TRIGS:
            raise ValueError(f"trig must be one of {', '.join(TRIGS)}, got {trig!r}")
        self.trig = trig
        self.dt_s = float(dt_s)
        self.backend = backend
        self._c = _consts(p)
        self._sc = _step_consts(self._c, self.dt_s)
        self.kernel_consts: np.ndarray | None = None
        if backend == "numba":
            from offboard.model import kernel

            self.kernel_consts = kernel.pack_consts(self._c, self._sc, self.dt_s, trig)

    def __call__(self, xt: np.ndarray, ut: np.ndarray, nt: np.ndarray | None = None) -> np.ndarray:
        if self.kernel_consts is None:
            return _step_t(xt, ut, self._c, self._sc, self.dt_s, nt, self.trig == "poly")
        from offboard.model import kernel

        # The result has the layout numpy's step gives (np.empty_like(xt)): later numpy
        # reductions (einsum in PathCost.finish) order their sums by the memory layout.
        out = np.empty_like(xt, dtype=float)
        res = out if out.flags.c_contiguous else np.empty(xt.shape)
        if nt is None:
            mode, noise = kernel.NOISE_NONE, kernel.EMPTY_NOISE
        else:
            mode = kernel.NOISE_COLUMN if nt.shape[1] == 1 else kernel.NOISE_FULL
            noise = np.ascontiguousarray(nt, dtype=float)
        kernel.step_into(
            np.ascontiguousarray(xt, dtype=float),
            np.ascontiguousarray(ut, dtype=float),
            noise,
            mode,
            self.kernel_consts,
            res,
        )
        if res is not out:
            out[...] = res
        return out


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
        self.j = col(j)
        self.decay_rate = col(p.rot_drag_n_m_s) / col(j)  # Ke / I, 1/s
        self.tau = p.rate_time_constant_s
        self.by_dt: dict[float, _StepConsts] = {}
        self.gyro = col([j[2] - j[1], j[0] - j[2], j[1] - j[0]])
        self.a = p.allocation
        self.a_inv = p.allocation_inv
        self.s2_max = p.max_rotor_speed_rad_s * p.max_rotor_speed_rad_s


def _column(v: list[float]) -> np.ndarray:
    return np.array(v).reshape(-1, 1)


class _StepConsts:
    """Per-step-size factors of the exact rate integration, shaped (3, 1)."""

    def __init__(self, c: _Consts, dt: float) -> None:
        from offboard.model import scalar_kernel as sk  # the same bits on every CPU

        k = (c.decay_rate * dt).ravel().tolist()
        self.decay = _column([sk.exp(-v) for v in k])  # E = exp(-Ke dt / I)
        # G = (1 - E) I / Ke: rate gained over the step per unit constant angular accel.
        self.gain = _column([-sk.expm1(-v) / v * dt if v > 1e-9 else dt for v in k])
        self.inv_gain_j = c.j / self.gain  # I / G: angular accel -> torque over the step
        lag = sk.exp(-dt / c.tau)  # first-order rate loop over one step
        self.lag_minus_decay = lag - self.decay
        self.one_minus_lag = 1.0 - lag


_CONSTS: dict[VehicleParams, _Consts] = {}


def _step_consts(c: _Consts, dt: float) -> _StepConsts:
    s = c.by_dt.get(dt)
    if s is None:
        s = c.by_dt[dt] = _StepConsts(c, dt)
    return s


def _consts(p: VehicleParams) -> _Consts:
    c = _CONSTS.get(p)
    if c is None:
        c = _CONSTS[p] = _Consts(p)
    return c


def _gyroscopic_t(rt: np.ndarray, c: _Consts) -> np.ndarray:
    """omega x J omega (eq. 4), rows (3, M) -> (3, M) N m."""
    out = np.empty_like(rt)
    np.multiply(rt[1], rt[2], out=out[0])
    np.multiply(rt[2], rt[0], out=out[1])
    np.multiply(rt[0], rt[1], out=out[2])
    out *= c.gyro
    return out


def _mix_t(wt: np.ndarray, c: _Consts) -> np.ndarray:
    s2 = c.a_inv @ wt
    np.maximum(s2, 0.0, out=s2)
    np.minimum(s2, c.s2_max, out=s2)
    return s2


def _command_wrench_t(
    xt: np.ndarray, ut: np.ndarray, c: _Consts, sc: _StepConsts
) -> tuple[np.ndarray, np.ndarray]:
    """Rate loop + eq. 9 + eq. 6 on rows: -> (wrench (4, M), gyroscopic torque (3, M))."""
    rt = xt[RATE]
    gyro = _gyroscopic_t(rt, c)
    demand = np.empty_like(ut)
    np.multiply(ut[0], c.fmax, out=demand[0])
    # Target rates omega_c + (omega - omega_c) lag, reached with a constant angular accel a:
    # omega_next = E omega + G a (exact under the drag), so a = (target - E omega) / G.
    # (omega - omega_c) lag + omega_c - E omega = omega (lag - E) + omega_c (1 - lag).
    tq = demand[1:]
    np.multiply(rt, sc.lag_minus_decay, out=tq)
    tq += sc.one_minus_lag * ut[1:]
    tq *= sc.inv_gain_j
    tq += gyro
    return c.a @ _mix_t(demand, c), gyro


def _linear_accel_t(
    xt: np.ndarray, s: np.ndarray, co: np.ndarray, neg_f: np.ndarray, c: _Consts
) -> np.ndarray:
    """Eq. 3 on rows: minus the specific thrust (M,) m/s^2, along body -z -> accel NED (3, M)."""
    # Body z axis in NED is the third column of R (eq. 1).
    spcr = s[1] * co[0]
    accel = np.empty_like(s)
    np.multiply(co[2], spcr, out=accel[0])
    accel[0] += s[2] * s[0]
    np.multiply(s[2], spcr, out=accel[1])
    accel[1] -= co[2] * s[0]
    np.multiply(co[1], co[0], out=accel[2])
    accel *= neg_f
    accel[2] += c.g
    accel -= c.drag_over_m * xt[VEL]
    return accel


def _step_t(
    xt: np.ndarray,
    ut: np.ndarray,
    c: _Consts,
    sc: _StepConsts,
    dt: float,
    nt: np.ndarray | None,
    poly_trig: bool = False,
) -> np.ndarray:
    att = xt[ATT]
    rt = xt[RATE]
    if poly_trig:  # the polynomial of rotations.sincos (TRIGS), as the kernel's
        s, co = sincos(att)
    else:
        s = np.sin(att)
        co = np.cos(att)
    w, gyro = _command_wrench_t(xt, ut, c, sc)
    accel = _linear_accel_t(xt, s, co, w[0] * -c.inv_m, c)
    ang = w[1:] - gyro  # eq. 4 without the drag term, which the exact update carries
    ang *= c.inv_j
    if nt is not None:
        accel += nt[:3]
        ang += nt[3:]
    out = np.empty_like(xt)
    # Position and velocity: eq. 15 as printed.
    np.multiply(accel, 0.5 * dt * dt, out=out[POS])
    out[POS] += xt[POS]
    out[POS] += dt * xt[VEL]
    np.multiply(accel, dt, out=out[VEL])
    out[VEL] += xt[VEL]
    # Rates: omega_next = E omega + G a, exact for the linear drag of eq. 4.
    rn = out[RATE]
    np.multiply(ang, sc.gain, out=rn)
    rn += sc.decay * rt
    # Attitude: dt * (omega + omega_next) / 2 mapped through the ZYX kinematics W(theta).
    inc = rt + rn
    inc *= 0.5 * dt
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
