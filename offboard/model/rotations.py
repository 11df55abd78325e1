"""Batched rotation helpers: ZYX Euler angles and quaternions, local NED <-> body FRD.

Euler angles are (roll, pitch, yaw) in rad with R = Rz(yaw) Ry(pitch) Rx(roll) (eq. 1), the
rotation that takes body FRD vectors into local NED. Quaternions are (w, x, y, z) for the same
rotation, as MAVLink's ATTITUDE_QUATERNION and SET_ATTITUDE_TARGET carry them.
All functions take a batch axis first: euler (M, 3), quaternions (M, 4).
"""

from __future__ import annotations

import numpy as np

PITCH_LIMIT_RAD = 0.5 * np.pi - 1e-3
"""Pitch is kept inside +-(pi/2 - 1 mrad) so that the ZYX kinematics stay finite."""


def rotation_matrix(euler_rad: np.ndarray) -> np.ndarray:
    """R (eq. 1) for euler (M, 3) rad -> (M, 3, 3), body FRD -> local NED."""
    s = np.sin(euler_rad)
    c = np.cos(euler_rad)
    sr, sp, sy = s[:, 0], s[:, 1], s[:, 2]
    cr, cp, cy = c[:, 0], c[:, 1], c[:, 2]
    R = np.empty((euler_rad.shape[0], 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return R


def euler_rates(euler_rad: np.ndarray, rates_frd_rad_s: np.ndarray) -> np.ndarray:
    """ZYX Euler angle derivatives (M, 3) rad/s from body rates (p, q, r) (M, 3) rad/s."""
    s = np.sin(euler_rad[:, :2])
    c = np.cos(euler_rad[:, :2])
    p, q, r = rates_frd_rad_s[:, 0], rates_frd_rad_s[:, 1], rates_frd_rad_s[:, 2]
    a = q * s[:, 0] + r * c[:, 0]
    out = np.empty_like(rates_frd_rad_s)
    out[:, 0] = p + a * (s[:, 1] / c[:, 1])
    out[:, 1] = q * c[:, 0] - r * s[:, 0]
    out[:, 2] = a / c[:, 1]
    return out


def euler_to_quaternion(euler_rad: np.ndarray) -> np.ndarray:
    """(M, 3) roll, pitch, yaw rad -> (M, 4) unit quaternion (w, x, y, z)."""
    h = 0.5 * np.asarray(euler_rad, dtype=float)
    s, c = np.sin(h), np.cos(h)
    sr, sp, sy = s[:, 0], s[:, 1], s[:, 2]
    cr, cp, cy = c[:, 0], c[:, 1], c[:, 2]
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=1,
    )


def quaternion_to_euler(q_wxyz: np.ndarray) -> np.ndarray:
    """(M, 4) quaternion (w, x, y, z), any norm > 0 -> (M, 3) roll, pitch, yaw rad."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


# sin and cos of the model step: fdlibm's polynomials after a Cody-Waite reduction by pi/2,
# written as plain IEEE operations (+, -, *, floor, compare) so that the numpy reference and the
# compiled kernel (offboard.model.kernel._sincos, the same lines) give the same bits, and the
# kernel's loop needs no libm call. Within 1 ulp of libm's over |x| <= 100 rad
# (tests/test_core_dynamics.py); NaN for a non-finite angle; accurate up to |x| ~ 1e5 rad.
SINCOS_TWO_OVER_PI = 6.36619772367581382433e-01
SINCOS_PIO2_1 = 1.57079632673412561417e00  # first 33 bits of pi/2: k * PIO2_1 is exact
SINCOS_PIO2_2 = 6.07710050630396597660e-11  # the next 33 bits: k * PIO2_2 is exact
SINCOS_PIO2_2T = 2.02226624879595063154e-21  # pi/2 - PIO2_1 - PIO2_2
SINCOS_SHIFT = 6755399441055744.0  # 1.5 * 2^52: (y + SHIFT) - SHIFT rounds y to an integer
SINCOS_S = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
SINCOS_C = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)


def sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sin x, cos x) of angles x (any shape) rad, the model step's: see SINCOS_* above.

    x = k pi/2 + r with |r| <= pi/4 carried as r + y (fdlibm's two-step reduction, good to
    about 118 bits of pi/2; y the part of r below its last place); the
    quadrant q = k mod 4 picks and signs the two polynomials."""
    s1, s2, s3, s4, s5, s6 = SINCOS_S
    c1, c2, c3, c4, c5, c6 = SINCOS_C
    k = (x * SINCOS_TWO_OVER_PI + SINCOS_SHIFT) - SINCOS_SHIFT
    t = x - k * SINCOS_PIO2_1
    w = k * SINCOS_PIO2_2
    r0 = t - w
    w = k * SINCOS_PIO2_2T - ((t - r0) - w)
    r = r0 - w
    y = (r0 - r) - w
    z = r * r
    v = z * r
    ps = s2 + z * (s3 + z * (s4 + z * (s5 + z * s6)))
    sin_r = r - ((z * (0.5 * y - v * ps) - y) - v * s1)
    pc = z * (c1 + z * (c2 + z * (c3 + z * (c4 + z * (c5 + z * c6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    cos_r = w + (((1.0 - w) - hz) + (z * pc - r * y))
    q = k - 4.0 * np.floor(k * 0.25)
    odd = (q == 1.0) | (q == 3.0)
    s = np.where(odd, cos_r, sin_r) * np.where(q >= 2.0, -1.0, 1.0)
    c = np.where(odd, sin_r, cos_r) * np.where((q == 1.0) | (q == 2.0), -1.0, 1.0)
    return s, c
