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
