# mypy: disable-error-code="misc, call-overload, no-untyped-def"
"""The stub's RK4 stages compiled (numba): ``Plant._derivative`` four times and their sum.

The same operations in the same order as ``sitl_stub.physics.Plant._derivative`` and the
stage sums of ``Plant.step`` on Python floats, compiled without fastmath (no fused
multiply-adds, no reassociation), so the same numbers bit for bit
(``tests/test_stub_physics_kernel.py``); about ten times cheaper than the Python stages, which
were most of a lockstep frame's cost in the stub (ten physics steps a frame). The quaternion
norm and the clamps stay in ``Plant.step`` (numpy's dot is BLAS's).

Explicit signature on C-contiguous float64 vectors with ``cache=True``: compiled, or loaded
from numba's cache, when this module is imported, never in flight.

Constants (``pack``): a (4, 4) row-major [0:16], 1/m [16], g [17], drag k/m x, y, z [18:21],
rotational drag [21:24], inertia [24:27], 1/motor time constant [27].
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from offboard.model.params import VehicleParams

NCONST = 28
_OPTS: dict[str, Any] = {"fastmath": False, "cache": True, "nogil": True, "error_model": "numpy"}


def pack(p: VehicleParams) -> np.ndarray:
    """The constants of eq. 2-7 as the kernel reads them (NCONST,), from the same Python
    floats ``physics._Coeffs`` holds."""
    c = np.empty(NCONST)
    c[0:16] = [float(v) for row in p.allocation for v in row]
    c[16] = 1.0 / p.mass_kg
    c[17] = p.gravity_m_s2
    c[18:21] = [k / p.mass_kg for k in p.drag_n_s_m]
    c[21:24] = [float(v) for v in p.rot_drag_n_m_s]
    c[24:27] = [float(v) for v in p.inertia_kg_m2]
    c[27] = 1.0 / p.motor_time_constant_s
    return c


@njit(
    "void(float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], "
    "float64[::1], float64[::1])",
    **_OPTS,
)
def derivative_into(s, cmd, wind, accel, ang, c, out):
    """``Plant._derivative`` into out (17,): state s (17,), rotor command (4,) rad/s, wind,
    acceleration and angular acceleration (3,) each, constants c (NCONST,)."""
    vn, ve, vd = s[3], s[4], s[5]
    w, x, y, z = s[6], s[7], s[8], s[9]
    p_, q_, r_ = s[10], s[11], s[12]
    s1, s2, s3, s4 = s[13], s[14], s[15], s[16]
    q1, q2, q3, q4 = s1 * s1, s2 * s2, s3 * s3, s4 * s4
    f = c[0] * q1 + c[1] * q2 + c[2] * q3 + c[3] * q4
    tx = c[4] * q1 + c[5] * q2 + c[6] * q3 + c[7] * q4
    ty = c[8] * q1 + c[9] * q2 + c[10] * q3 + c[11] * q4
    tz = c[12] * q1 + c[13] * q2 + c[14] * q3 + c[15] * q4
    zx = 2.0 * (x * z + w * y)
    zy = 2.0 * (y * z - w * x)
    zz = 1.0 - 2.0 * (x * x + y * y)
    fm = f * c[16]
    an = -fm * zx - c[18] * (vn - wind[0])
    ae = -fm * zy - c[19] * (ve - wind[1])
    ad = -fm * zz + c[17] - c[20] * (vd - wind[2])
    jx, jy, jz = c[24], c[25], c[26]
    dp = (tx - (jz - jy) * q_ * r_ - c[21] * p_) / jx
    dq = (ty - (jx - jz) * r_ * p_ - c[22] * q_) / jy
    dr = (tz - (jy - jx) * p_ * q_ - c[23] * r_) / jz
    inv_tm = c[27]
    out[0] = vn
    out[1] = ve
    out[2] = vd
    out[3] = an + accel[0]
    out[4] = ae + accel[1]
    out[5] = ad + accel[2]
    out[6] = 0.5 * (-x * p_ - y * q_ - z * r_)
    out[7] = 0.5 * (w * p_ + y * r_ - z * q_)
    out[8] = 0.5 * (w * q_ - x * r_ + z * p_)
    out[9] = 0.5 * (w * r_ + x * q_ - y * p_)
    out[10] = dp + ang[0]
    out[11] = dq + ang[1]
    out[12] = dr + ang[2]
    out[13] = (cmd[0] - s1) * inv_tm
    out[14] = (cmd[1] - s2) * inv_tm
    out[15] = (cmd[2] - s3) * inv_tm
    out[16] = (cmd[3] - s4) * inv_tm


@njit(
    "float64[::1](float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], "
    "float64, float64[::1])",
    **_OPTS,
)
def rk4_stages(x0, cmd, wind, accel, ang, dt_s, c):
    """One classical RK4 step of the state x0 (17,) -> the new state (17,), before the
    quaternion is renormalized and the rotor speeds clamped (``Plant.step``)."""
    n = x0.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xs = np.empty(n)
    h2 = 0.5 * dt_s
    derivative_into(x0, cmd, wind, accel, ang, c, k1)
    for i in range(n):
        xs[i] = x0[i] + h2 * k1[i]
    derivative_into(xs, cmd, wind, accel, ang, c, k2)
    for i in range(n):
        xs[i] = x0[i] + h2 * k2[i]
    derivative_into(xs, cmd, wind, accel, ang, c, k3)
    for i in range(n):
        xs[i] = x0[i] + dt_s * k3[i]
    derivative_into(xs, cmd, wind, accel, ang, c, k4)
    h6 = dt_s / 6.0
    out = np.empty(n)
    for i in range(n):
        out[i] = x0[i] + h6 * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i])
    return out
