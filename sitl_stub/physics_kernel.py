# mypy: disable-error-code="call-overload, call-arg, misc, no-untyped-def"
"""The stub's physics step compiled (numba): rate loop, mixer, RK4 and ground contact in one call.

A call of ``physics_steps(s, io, k, 1)`` does what ``Vehicle._control`` + ``Plant.step`` do for one
physics step once the autopilot's demand is known (``sitl_stub.fast_step`` fills ``io`` and
reads it back): the attitude P loop (``flight.attitude_rates``) or the rate clip, the body-rate
PID (``flight.RatePID.torque``, no D term), the prioritized mixer (``physics.mix_prioritized``),
the square root to rotor speeds, the RK4 step on the 17-state (``Plant.step``) and the ground
contact (``Plant._ground_contact``), and the yaw the autopilot is told.

This kernel defines the stub's numbers, the same bits on every CPU numba compiles for: IEEE's
+, -, *, / and sqrt (each defined to the last bit) in the order written here, fastmath off (no
reassociation, no contraction into fused multiply-adds), no libm, no BLAS, no SVML: atan2 and
sincos are ``offboard.model.fma_kernel``'s, written out in those operations and fma (one
rounding on every CPU; LLVM calls the C library's exact ``fma`` where there is no instruction).
Every sum
of products is written left to right (a0 w0 + a1 w1 + a2 w2 + a3 w3, the mixer's A^-1 w too).
The readable reference is those functions (numpy, its BLAS and libm);
``tests/test_stub_physics_kernel.py`` checks that the two agree within a stated tolerance on
random states and inputs and over whole scripted flights (``sitl_stub.scripted``), and
``tests/test_stub_kernel_hash.py`` that the outputs over fixed inputs hash to the committed value
(also compiled for other CPUs). Explicit signature, compiled or loaded from numba's cache when
this module is imported (``cache=True``), into a folder of its own keyed on the stub's kernel
sources, apart from offboard's.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit

from offboard.model.fma_kernel import atan2 as _atan2
from offboard.model.fma_kernel import sincos as _sincos
from sitl_stub.fast_step import cache_folder

# Layout of io (per-step inputs and outputs, float64).
IO_MODE = 0  # MODE_OFF, MODE_RATES (io[IO_RATES] clipped), MODE_ATTITUDE (io[IO_Q] tracked)
IO_THRUST = 1  # normalized collective 0..1
IO_RATES = 2  # (3,) rad/s FRD, rates demand (MODE_RATES)
IO_Q = 5  # (4,) attitude setpoint w, x, y, z (MODE_ATTITUDE)
IO_WIND = 9  # (3,) m/s NED
IO_ACCEL = 12  # (3,) m/s^2 process noise
IO_ANG = 15  # (3,) rad/s^2 process noise
IO_INTEGRAL = 18  # (3,) N m, the rate PID's integral (in and out)
IO_GROUND = 21  # 1.0 resting on the ground (in and out)
IO_RATES_SP = 22  # (3,) rad/s, the rates the rate loop was asked for (out)
IO_ROTOR_CMD = 25  # (4,) rad/s, rotor speed command (out)
IO_YAW = 29  # rad, the yaw the autopilot is told (out)
N_IO = 30

MODE_OFF, MODE_RATES, MODE_ATTITUDE = 0.0, 1.0, 2.0

# Layout of k (constants of one vehicle, float64).
K_AINV = 0  # (16,) A^-1 row-major
K_A = 16  # (16,) A row-major
K_INV_M, K_G = 32, 33
K_KX = 34  # (3,) drag / mass
K_KE = 37  # (3,) rotational drag (plant)
K_J = 40  # (3,) inertia (plant)
K_INV_TAU_M = 43
K_S_MAX, K_S2_MAX, K_THRUST_HI, K_MAX_THRUST = 44, 45, 46, 47
K_KP, K_KI = 48, 51  # (3,) rate PID gains
K_I_LIMIT = 54
K_PID_KE, K_PID_J = 55, 58  # (3,) the rate PID's feed-forward constants
K_DT = 61
K_MAX_RATE, K_ATT_GAIN = 62, 65  # (3,) each
N_K = 68

_OPTS = {"fastmath": False, "nogil": True, "error_model": "numpy"}


@njit(inline="always", **_OPTS)
def _np_clip(x: float, lo: float, hi: float) -> float:
    m = x if (x != x or x > lo) else lo
    return m if (m != m or m < hi) else hi


@njit(inline="always", **_OPTS)
def _py_clamp(v: float, lo: float, hi: float) -> float:
    """Python's min(max(v, lo), hi)."""
    m = lo if lo > v else v
    return hi if hi < m else m


@njit(inline="always", **_OPTS)
def _fit_scale(b: np.ndarray, d: np.ndarray, upper: float) -> float:
    """physics._fit_scale with Python's min and max."""
    lam = 1.0
    for i in range(4):
        bi, di = b[i], d[i]
        if di > 0 and bi + di > upper:
            x = (upper - bi) / di
            m = x if x > 0.0 else 0.0
            lam = m if m < lam else lam
        elif di < 0 and bi + di < 0.0:
            x = -bi / di
            m = x if x > 0.0 else 0.0
            lam = m if m < lam else lam
    return lam


@njit(inline="always", **_OPTS)
def _derivative(x: np.ndarray, cmd: np.ndarray, io: np.ndarray, k: np.ndarray, out: np.ndarray):
    """Plant._derivative of x (17,) into out (17,)."""
    vn, ve, vd = x[3], x[4], x[5]
    w, qx, qy, qz = x[6], x[7], x[8], x[9]
    p_, q_, r_ = x[10], x[11], x[12]
    s1, s2, s3, s4 = x[13], x[14], x[15], x[16]
    q1, q2, q3, q4 = s1 * s1, s2 * s2, s3 * s3, s4 * s4
    a = K_A
    f = k[a] * q1 + k[a + 1] * q2 + k[a + 2] * q3 + k[a + 3] * q4
    tx = k[a + 4] * q1 + k[a + 5] * q2 + k[a + 6] * q3 + k[a + 7] * q4
    ty = k[a + 8] * q1 + k[a + 9] * q2 + k[a + 10] * q3 + k[a + 11] * q4
    tz = k[a + 12] * q1 + k[a + 13] * q2 + k[a + 14] * q3 + k[a + 15] * q4
    zx = 2.0 * (qx * qz + w * qy)
    zy = 2.0 * (qy * qz - w * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    fm = f * k[K_INV_M]
    an = -fm * zx - k[K_KX] * (vn - io[IO_WIND])
    ae = -fm * zy - k[K_KX + 1] * (ve - io[IO_WIND + 1])
    ad = -fm * zz + k[K_G] - k[K_KX + 2] * (vd - io[IO_WIND + 2])
    jx, jy, jz = k[K_J], k[K_J + 1], k[K_J + 2]
    dp = (tx - (jz - jy) * q_ * r_ - k[K_KE] * p_) / jx
    dq = (ty - (jx - jz) * r_ * p_ - k[K_KE + 1] * q_) / jy
    dr = (tz - (jy - jx) * p_ * q_ - k[K_KE + 2] * r_) / jz
    inv_tm = k[K_INV_TAU_M]
    out[0], out[1], out[2] = vn, ve, vd
    out[3] = an + io[IO_ACCEL]
    out[4] = ae + io[IO_ACCEL + 1]
    out[5] = ad + io[IO_ACCEL + 2]
    out[6] = 0.5 * (-qx * p_ - qy * q_ - qz * r_)
    out[7] = 0.5 * (w * p_ + qy * r_ - qz * q_)
    out[8] = 0.5 * (w * q_ - qx * r_ + qz * p_)
    out[9] = 0.5 * (w * r_ + qx * q_ - qy * p_)
    out[10] = dp + io[IO_ANG]
    out[11] = dq + io[IO_ANG + 1]
    out[12] = dr + io[IO_ANG + 2]
    out[13] = (cmd[0] - s1) * inv_tm
    out[14] = (cmd[1] - s2) * inv_tm
    out[15] = (cmd[2] - s3) * inv_tm
    out[16] = (cmd[3] - s4) * inv_tm


@njit(inline="always", **_OPTS)
def _yaw(w: float, x: float, y: float, z: float) -> float:
    """physics._euler(...)[2]."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return _atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@njit(inline="always", **_OPTS)
def _rotor_command(s: np.ndarray, io: np.ndarray, k: np.ndarray, cmd: np.ndarray) -> None:
    """Vehicle._control after the demand: rates setpoint, rate PID, mixer, sqrt -> cmd (4,)."""
    mode = io[IO_MODE]
    if mode == MODE_OFF:
        for i in range(3):
            io[IO_INTEGRAL + i] = 0.0
            io[IO_RATES_SP + i] = 0.0
        for i in range(4):
            cmd[i] = 0.0
        return
    if mode == MODE_RATES:
        for i in range(3):
            mr = k[K_MAX_RATE + i]
            io[IO_RATES_SP + i] = _np_clip(io[IO_RATES + i], -mr, mr)
    else:  # flight.attitude_rates(q_sp, q, gain, max_rate)
        aw, ax, ay, az = s[6], -s[7], -s[8], -s[9]
        bw, bx, by, bz = io[IO_Q], io[IO_Q + 1], io[IO_Q + 2], io[IO_Q + 3]
        e0 = aw * bw - ax * bx - ay * by - az * bz
        e1 = aw * bx + ax * bw + ay * bz - az * by
        e2 = aw * by - ax * bz + ay * bw + az * bx
        e3 = aw * bz + ax * by - ay * bx + az * bw
        if e0 < 0.0:
            e1, e2, e3 = -e1, -e2, -e3
        m0, m1, m2 = k[K_MAX_RATE], k[K_MAX_RATE + 1], k[K_MAX_RATE + 2]
        io[IO_RATES_SP] = _np_clip((2.0 * k[K_ATT_GAIN]) * e1, -m0, m0)
        io[IO_RATES_SP + 1] = _np_clip((2.0 * k[K_ATT_GAIN + 1]) * e2, -m1, m1)
        io[IO_RATES_SP + 2] = _np_clip((2.0 * k[K_ATT_GAIN + 2]) * e3, -m2, m2)
    if io[IO_GROUND] != 0.0:  # RatePID.reset()
        for i in range(3):
            io[IO_INTEGRAL + i] = 0.0
    # RatePID.torque
    dt, il = k[K_DT], k[K_I_LIMIT]
    p_, q_, r_ = s[10], s[11], s[12]
    jx, jy, jz = k[K_PID_J], k[K_PID_J + 1], k[K_PID_J + 2]
    gyro = ((jz - jy) * q_ * r_, (jx - jz) * r_ * p_, (jy - jx) * p_ * q_)
    w = np.empty(4)
    w[0] = io[IO_THRUST] * k[K_MAX_THRUST]
    for i in range(3):
        rate = s[10 + i]
        err = io[IO_RATES_SP + i] - rate
        integral = _np_clip(io[IO_INTEGRAL + i] + k[K_KI + i] * err * dt, -il, il)
        io[IO_INTEGRAL + i] = integral
        out = k[K_KP + i] * err + integral
        w[1 + i] = out + k[K_PID_KE + i] * rate + gyro[i]
    # physics.mix_prioritized
    s2_max = k[K_S2_MAX]
    direct = np.empty(4)
    inside = True
    for i in range(4):
        a = K_AINV + 4 * i
        v = k[a] * w[0] + k[a + 1] * w[1] + k[a + 2] * w[2] + k[a + 3] * w[3]
        direct[i] = v
        inside = inside and (0.0 <= v <= s2_max)
    if inside:
        for i in range(4):
            cmd[i] = math.sqrt(direct[i])
        return
    thrust = _np_clip(w[0], 0.0, k[K_THRUST_HI])
    base = np.empty(4)
    rp = np.empty(4)
    for i in range(4):
        a = K_AINV + 4 * i
        base[i] = k[a] * thrust
        rp[i] = k[a + 1] * w[1] + k[a + 2] * w[2]
    scale_rp = _fit_scale(base, rp, s2_max)
    yaw = np.empty(4)
    for i in range(4):
        base[i] = base[i] + scale_rp * rp[i]
        yaw[i] = k[K_AINV + 4 * i + 3] * w[3]
    scale_yaw = _fit_scale(base, yaw, s2_max)
    for i in range(4):
        cmd[i] = math.sqrt(_np_clip(base[i] + scale_yaw * yaw[i], 0.0, s2_max))


@njit(inline="always", **_OPTS)
def _ground_contact(s: np.ndarray, io: np.ndarray, k: np.ndarray, n0: float, e0: float) -> None:
    """Plant._ground_contact; (n0, e0) the position before the step."""
    was_on_ground = io[IO_GROUND] != 0.0
    if s[2] < 0.0:
        io[IO_GROUND] = 0.0
        return
    s[2] = 0.0
    if s[5] > 0.0:
        s[5] = 0.0
    # the vertical acceleration at rest (Plant.derivative(rest, ...)[5], noise-free)
    s1, s2, s3, s4 = s[13], s[14], s[15], s[16]
    a = K_A
    f = k[a] * (s1 * s1) + k[a + 1] * (s2 * s2) + k[a + 2] * (s3 * s3) + k[a + 3] * (s4 * s4)
    qx, qy = s[7], s[8]
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    fm = f * k[K_INV_M]
    ad = -fm * zz + k[K_G] - k[K_KX + 2] * (0.0 - io[IO_WIND + 2])
    if ad + 0.0 < 0.0:
        io[IO_GROUND] = 0.0
        return
    if was_on_ground:
        s[0], s[1] = n0, e0
    io[IO_GROUND] = 1.0
    yaw = _yaw(s[6], s[7], s[8], s[9])
    for i in range(3, 6):
        s[i] = 0.0
    for i in range(10, 13):
        s[i] = 0.0
    sin_half, cos_half = _sincos(0.5 * yaw)
    s[6] = cos_half
    s[7] = 0.0
    s[8] = 0.0
    s[9] = sin_half


# The cache folder is chosen when a cached function is decorated: this module's own (keyed on
# sitl_stub/**/*kernel*.py, from $NUMBA_CACHE_DIR whatever offboard's kernels set since), then
# numba's setting as it was (offboard's kernels key theirs).
_USER_CACHE_DIR = numba.config.CACHE_DIR  # type: ignore[attr-defined]
numba.config.CACHE_DIR = str(cache_folder())  # type: ignore[attr-defined]


@njit(inline="always", **_OPTS)
def _step(s: np.ndarray, io: np.ndarray, k: np.ndarray) -> None:
    """One physics step of the state s (17,) in place (see physics_steps)."""
    cmd = np.empty(4)
    _rotor_command(s, io, k, cmd)
    s_max = k[K_S_MAX]
    for i in range(4):
        io[IO_ROTOR_CMD + i] = cmd[i]
        cmd[i] = _py_clamp(cmd[i], 0.0, s_max)
    dt = k[K_DT]
    h2 = 0.5 * dt
    x0 = s.copy()
    k1, k2, k3, k4 = np.empty(17), np.empty(17), np.empty(17), np.empty(17)
    x = np.empty(17)
    _derivative(x0, cmd, io, k, k1)
    for i in range(17):
        x[i] = x0[i] + h2 * k1[i]
    _derivative(x, cmd, io, k, k2)
    for i in range(17):
        x[i] = x0[i] + h2 * k2[i]
    _derivative(x, cmd, io, k, k3)
    for i in range(17):
        x[i] = x0[i] + dt * k3[i]
    _derivative(x, cmd, io, k, k4)
    h6 = dt / 6.0
    for i in range(17):
        x[i] = x0[i] + h6 * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i])
    norm = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
    for i in range(6, 10):
        x[i] = x[i] / norm
    for i in range(13, 17):
        x[i] = _py_clamp(x[i], 0.0, s_max)
    finite = True
    for i in range(17):
        finite = finite and math.isfinite(x[i])
    if finite:
        for i in range(17):
            s[i] = x[i]
    _ground_contact(s, io, k, x0[0], x0[1])
    io[IO_YAW] = _yaw(s[6], s[7], s[8], s[9])


@njit("int64(float64[::1], float64[::1], float64[::1], int64)", cache=True, **_OPTS)
def physics_steps(s: np.ndarray, io: np.ndarray, k: np.ndarray, n: int) -> int:
    """Up to n physics steps of the state s (17,) in place under the same inputs; io (N_IO,)
    the demand, disturbance and loop state in, the loop state and the records out; k (N_K,)
    the vehicle's constants. Stops after a step that changed io[IO_GROUND] (the autopilot's
    demand may follow the landed state). -> the number of steps done (>= 1 when n >= 1)."""
    done = 0
    while done < n:
        ground = io[IO_GROUND]
        _step(s, io, k)
        done += 1
        if io[IO_GROUND] != ground:
            break
    return done


numba.config.CACHE_DIR = _USER_CACHE_DIR  # type: ignore[attr-defined]
