"""The stub vehicle's true physics: rotors with a motor lag, eq. 2-9 allocation, eq. 3-4, RK4.

The equations of motion come from ``offboard.model.dynamics`` (eq. 3 and 4 in NED/FRD); this
module keeps its own state, integrator, motor model, mixer priorities and ground contact.

The attitude is integrated as a unit quaternion (w, x, y, z), body FRD -> local NED, rather than
as Euler angles, so that the plant stays finite at any attitude (the ZYX Euler kinematics are
singular at pitch +-90 deg, which a fuzzed or broken controller can reach). Euler angles are
derived from the quaternion when eq. 3 needs them and for the records.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.model import dynamics
from offboard.model.params import VehicleParams

# Layout of the integrated state vector (17,): pos NED m, vel NED m/s, quaternion (w, x, y, z),
# body rates FRD rad/s, rotor speeds rad/s.
POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
RATE = slice(10, 13)
ROTOR = slice(13, 17)
NS = 17


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of two quaternions (4,) (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_to_euler(q_wxyz: np.ndarray) -> np.ndarray:
    """Quaternion (4,) -> roll, pitch, yaw (3,) rad (ZYX), as offboard.model.rotations."""
    return np.array(_euler(*(float(v) for v in q_wxyz)))


def _euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def mix_prioritized(wrench_cmd: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Eq. 9 with PX4-like saturation priorities: wrench (4,) [F N, tau N m] -> s^2 (4,).

    Thrust is first limited to what the rotors can give; roll/pitch torque is scaled down until
    it fits around that thrust; yaw torque (the weakest axis of this airframe) gets what is left.
    Without saturation the result equals A^-1 wrench exactly. Output is in [0, s_max^2].
    """
    s2_max = p.max_rotor_speed_rad_s**2
    a_inv = p.allocation_inv
    w = np.asarray(wrench_cmd, dtype=float)
    direct = a_inv @ w
    if all(0.0 <= v <= s2_max for v in direct.tolist()):  # False for NaN, as min()/max()
        return direct
    # On Python floats from here (numpy's elementwise operations on one float at a time).
    thrust = _np_clip(float(w[0]), 0.0, 4.0 * p.thrust_coeff_n_s2 * s2_max)
    a0, a3 = _columns(p)
    base = [a * thrust for a in a0]
    rp = (a_inv[:, 1:3] @ w[1:3]).tolist()
    scale_rp = _fit_scale(base, rp, s2_max)
    base_rp = [b + scale_rp * d for b, d in zip(base, rp, strict=True)]
    wy = float(w[3])
    yaw = [a * wy for a in a3]
    scale_yaw = _fit_scale(base_rp, yaw, s2_max)
    return np.array(
        [_np_clip(b + scale_yaw * d, 0.0, s2_max) for b, d in zip(base_rp, yaw, strict=True)]
    )


_COLUMNS: dict[VehicleParams, tuple[list[float], list[float]]] = {}


def _columns(p: VehicleParams) -> tuple[list[float], list[float]]:
    """Columns 0 (thrust) and 3 (yaw) of A^-1 as Python floats, per vehicle."""
    cols = _COLUMNS.get(p)
    if cols is None:
        a_inv = np.asarray(p.allocation_inv, dtype=float)
        cols = _COLUMNS[p] = (a_inv[:, 0].tolist(), a_inv[:, 3].tolist())
    return cols


def _np_clip(x: float, lo: float, hi: float) -> float:
    """np.clip(x, lo, hi) of one float, bit for bit: NaN kept, and numpy's max(a, b) is
    (a > b ? a : b), so a tie (-0.0 against 0.0) gives b."""
    m = x if (x != x or x > lo) else lo
    return m if (m != m or m < hi) else hi


def _fit_scale(base: list[float], delta: list[float], upper: float) -> float:
    """Largest lam in [0, 1] with base + lam*delta inside [0, upper] (base assumed inside)."""
    lam = 1.0
    for b, d in zip(base, delta, strict=True):
        if d > 0 and b + d > upper:
            lam = min(lam, max(0.0, (upper - b) / d))
        elif d < 0 and b + d < 0.0:
            lam = min(lam, max(0.0, -b / d))
    return lam


@dataclass
class Disturbance:
    """What the environment adds during one physics step (held constant over it).

    wind_ned_m_s (3,): air velocity NED, m/s (drag acts on the air-relative velocity).
    accel_ned_m_s2 (3,), ang_accel_frd_rad_s2 (3,): process noise xi (eq. 15) as accelerations.
    """

    wind_ned_m_s: np.ndarray
    accel_ned_m_s2: np.ndarray
    ang_accel_frd_rad_s2: np.ndarray

    @staticmethod
    def none() -> Disturbance:
        z = np.zeros(3)
        return Disturbance(z, z, z)


class _Coeffs:
    """Scalar constants of eq. 2-7 for the fast derivative."""

    def __init__(self, p: VehicleParams) -> None:
        self.a = [tuple(float(v) for v in row) for row in p.allocation]
        self.inv_m = 1.0 / p.mass_kg
        self.g = p.gravity_m_s2
        self.kx, self.ky, self.kz = (k / p.mass_kg for k in p.drag_n_s_m)
        self.ke = tuple(float(v) for v in p.rot_drag_n_m_s)
        self.j = tuple(float(v) for v in p.inertia_kg_m2)
        self.inv_tau_m = 1.0 / p.motor_time_constant_s


class Plant:
    """The true quadcopter: state, RK4 integration at a fixed step, ground contact at d = 0.

    ``s`` holds the state (17,) (see the module constants). Rotor speeds follow their command
    with the first-order lag ``motor_time_constant_s``.
    """

    def __init__(self, p: VehicleParams, pos_ned_m: np.ndarray | None = None, yaw_rad: float = 0.0):
        self.p = p
        self.s = np.zeros(NS)
        if pos_ned_m is not None:
            self.s[POS] = pos_ned_m
        self.s[QUAT] = [np.cos(0.5 * yaw_rad), 0.0, 0.0, np.sin(0.5 * yaw_rad)]
        self.on_ground = bool(self.s[2] >= 0.0)
        self.s[2] = min(self.s[2], 0.0)
        self._c = _Coeffs(p)

    # ---- views -------------------------------------------------------------------------
    @property
    def pos_ned_m(self) -> np.ndarray:
        return self.s[POS].copy()

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        return self.s[VEL].copy()

    @property
    def quat_wxyz(self) -> np.ndarray:
        return self.s[QUAT].copy()

    @property
    def euler_rad(self) -> np.ndarray:
        return quat_to_euler(self.s[QUAT])

    @property
    def rates_frd_rad_s(self) -> np.ndarray:
        return self.s[RATE].copy()

    @property
    def rotor_speed_rad_s(self) -> np.ndarray:
        return self.s[ROTOR].copy()

    def state12(self) -> np.ndarray:
        """The model's state (12,): pos, vel, euler (roll, pitch, yaw), rates."""
        return np.concatenate([self.s[POS], self.s[VEL], self.euler_rad, self.s[RATE]])

    def wrench(self) -> np.ndarray:
        """Wrench (4,) [F N, tau_x, tau_y, tau_z N m] the rotors produce now (eq. 2, 6)."""
        return dynamics.wrench((self.s[ROTOR] ** 2).reshape(1, 4), self.p)[0]

    # ---- dynamics ----------------------------------------------------------------------
    def derivative(self, s: np.ndarray, rotor_cmd: np.ndarray, dist: Disturbance) -> np.ndarray:
        """ds/dt (17,) for rotor speed command (4,) rad/s and a disturbance.

        Eq. 2/6 (rotor wrench), eq. 3 (translation, thrust along body -z, drag on the
        air-relative velocity) and eq. 4 (rotation) of offboard.model.dynamics, written on
        scalars for speed; tests/test_stub_physics.py checks them against the model's functions.
        """
        return np.array(
            self._derivative(
                s.tolist(),
                rotor_cmd.tolist(),
                dist.wind_ned_m_s.tolist(),
                dist.accel_ned_m_s2.tolist(),
                dist.ang_accel_frd_rad_s2.tolist(),
            )
        )

    def _derivative(
        self,
        s: list[float],
        rotor_cmd: list[float],
        wind: list[float],
        accel: list[float],
        ang_accel: list[float],
    ) -> list[float]:
        """``derivative`` on Python floats (the RK4 stages stay off numpy: a 17-element array
        costs more in call overhead than its arithmetic); the same operations in the same
        order, so the same numbers."""
        c = self._c
        _, _, _, vn, ve, vd, w, x, y, z, p_, q_, r_, s1, s2, s3, s4 = s
        wn, we, wd = wind
        q1, q2, q3, q4 = s1 * s1, s2 * s2, s3 * s3, s4 * s4
        (a00, a01, a02, a03), (a10, a11, a12, a13), (a20, a21, a22, a23), (a30, a31, a32, a33) = c.a
        f = a00 * q1 + a01 * q2 + a02 * q3 + a03 * q4
        tx = a10 * q1 + a11 * q2 + a12 * q3 + a13 * q4
        ty = a20 * q1 + a21 * q2 + a22 * q3 + a23 * q4
        tz = a30 * q1 + a31 * q2 + a32 * q3 + a33 * q4
        # Third column of R (body z axis in NED) from the quaternion.
        zx = 2.0 * (x * z + w * y)
        zy = 2.0 * (y * z - w * x)
        zz = 1.0 - 2.0 * (x * x + y * y)
        fm = f * c.inv_m
        an = -fm * zx - c.kx * (vn - wn)
        ae = -fm * zy - c.ky * (ve - we)
        ad = -fm * zz + c.g - c.kz * (vd - wd)
        jx, jy, jz = c.j
        dp = (tx - (jz - jy) * q_ * r_ - c.ke[0] * p_) / jx
        dq = (ty - (jx - jz) * r_ * p_ - c.ke[1] * q_) / jy
        dr = (tz - (jy - jx) * p_ * q_ - c.ke[2] * r_) / jz
        na, nb, nc = accel
        ra, rb, rc = ang_accel
        inv_tm = c.inv_tau_m
        c1, c2, c3, c4 = rotor_cmd
        return [
            vn,
            ve,
            vd,
            an + na,
            ae + nb,
            ad + nc,
            0.5 * (-x * p_ - y * q_ - z * r_),
            0.5 * (w * p_ + y * r_ - z * q_),
            0.5 * (w * q_ - x * r_ + z * p_),
            0.5 * (w * r_ + x * q_ - y * p_),
            dp + ra,
            dq + rb,
            dr + rc,
            (c1 - s1) * inv_tm,
            (c2 - s2) * inv_tm,
            (c3 - s3) * inv_tm,
            (c4 - s4) * inv_tm,
        ]

    def accel_ned_m_s2(self, dist: Disturbance | None = None) -> np.ndarray:
        """Translational acceleration (3,) m/s^2 now (eq. 3), without process noise."""
        d = dist or Disturbance.none()
        nd = Disturbance(d.wind_ned_m_s, np.zeros(3), np.zeros(3))
        return self.derivative(self.s, self.s[ROTOR], nd)[VEL]

    def step(self, dt_s: float, rotor_cmd: np.ndarray, dist: Disturbance) -> None:
        """Advance by dt_s with one classical RK4 step, then apply ground contact.

        The stages run on Python floats (s0 + (h k) per component, k1 + 2 k2 + 2 k3 + k4 left
        to right): numpy's elementwise formulation at a third of its cost. A step that is not
        finite in every component is not taken."""
        s_max = self.p.max_rotor_speed_rad_s
        cmd = [min(max(v, 0.0), s_max) for v in np.asarray(rotor_cmd).tolist()]
        wind = dist.wind_ned_m_s.tolist()
        accel = dist.accel_ned_m_s2.tolist()
        ang = dist.ang_accel_frd_rad_s2.tolist()
        f = self._derivative
        s0 = self.s
        x0 = s0.tolist()
        h2 = 0.5 * dt_s
        k1 = f(x0, cmd, wind, accel, ang)
        k2 = f([a + h2 * b for a, b in zip(x0, k1, strict=True)], cmd, wind, accel, ang)
        k3 = f([a + h2 * b for a, b in zip(x0, k2, strict=True)], cmd, wind, accel, ang)
        k4 = f([a + dt_s * b for a, b in zip(x0, k3, strict=True)], cmd, wind, accel, ang)
        h6 = dt_s / 6.0
        s1 = np.array(
            [
                a + h6 * (((b + 2.0 * c) + 2.0 * d) + e)
                for a, b, c, d, e in zip(x0, k1, k2, k3, k4, strict=True)
            ]
        )
        q = s1[QUAT]
        q /= math.sqrt(q.dot(q))  # np.linalg.norm's value
        s1[ROTOR] = [min(max(v, 0.0), s_max) for v in s1[ROTOR].tolist()]
        if not np.isfinite(s1).all():  # never expected; keep the plant alive regardless
            s1 = s0.copy()
        self.s = s1
        self._ground_contact(dist, s0)

    def _ground_contact(self, dist: Disturbance, before: np.ndarray) -> None:
        """The ground at d = 0 stops the vehicle; resting on it, the vehicle sits level."""
        s = self.s
        if s[2] < 0.0:
            self.on_ground = False
            return
        s[2] = 0.0
        if s[5] > 0.0:
            s[5] = 0.0
        # Would the vehicle, at rest here, accelerate upwards? Then it lifts off.
        rest = s.copy()
        rest[VEL] = 0.0
        nd = Disturbance(dist.wind_ned_m_s, np.zeros(3), np.zeros(3))
        if self.derivative(rest, s[ROTOR], nd)[5] < 0.0:
            self.on_ground = False
            return
        if self.on_ground:  # it was resting already: friction holds it in place
            s[0:2] = before[0:2]
        self.on_ground = True
        yaw = self.euler_rad[2]
        s[VEL] = 0.0
        s[RATE] = 0.0
        s[QUAT] = [np.cos(0.5 * yaw), 0.0, 0.0, np.sin(0.5 * yaw)]
