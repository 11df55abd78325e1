"""The stub's own inner loops, as PX4 runs them: body-rate PID, attitude P, position hold/land.

All SI: rates rad/s FRD, torques N m, positions NED m. No I/O; the vehicle calls these once per
physics step with the true state (the stub's estimator is perfect).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from offboard.model.params import VehicleParams
from sitl_stub.physics import quat_multiply


def rate_gain(p: VehicleParams) -> np.ndarray:
    """Proportional gain (3,) N m/(rad/s) that places the closed rate loop's slow pole at 1/tau.

    With the damping and gyroscopic terms fed forward, the rate loop with the motor lag tau_m is
    J tau_m s^2 + (J + Ke tau_m) s + Kp = 0; Kp is chosen so that s = -1/tau is a root, which
    leaves the other pole at -(J + Ke tau_m)/(J tau_m) + 1/tau, much faster. The achieved rate
    response is then close to the first-order lag of rate_time_constant_s that the controller's
    model assumes.
    """
    j = p.inertia
    ke = np.asarray(p.rot_drag_n_m_s, dtype=float)
    tau, tau_m = p.rate_time_constant_s, p.motor_time_constant_s
    a2 = j * tau_m
    a1 = j + ke * tau_m
    kp = a1 / tau - a2 / (tau * tau)
    # If the motor is too slow for that placement, fall back to a critically damped loop.
    crit = a1 * a1 / (4.0 * a2)
    return np.minimum(kp, crit)


class RatePID:
    """Body-rate controller: P + I (anti-windup) + D on measurement + feed-forward of eq. 4.

    The feed-forward cancels Ke omega + omega x J omega, so that the P term alone sets the loop
    (see rate_gain). The I term is slow (integral time 1 s) and clamped; it only trims biases.
    """

    def __init__(self, p: VehicleParams, integral_time_s: float = 1.0, i_limit_n_m: float = 0.05):
        self.p = p
        self.kp = rate_gain(p)
        self.ki = self.kp / integral_time_s
        self.kd = np.zeros(3)
        self.i_limit = i_limit_n_m
        self.ke = np.asarray(p.rot_drag_n_m_s, dtype=float)
        self.j = p.inertia
        self.integral = np.zeros(3)
        self._prev_rates: np.ndarray | None = None

    def reset(self) -> None:
        self.integral[:] = 0.0
        self._prev_rates = None

    def torque(self, rates_cmd: np.ndarray, rates: np.ndarray, dt_s: float) -> np.ndarray:
        """Torque demand (3,) N m for commanded and measured body rates (3,) rad/s."""
        err = rates_cmd - rates
        self.integral = np.clip(self.integral + self.ki * err * dt_s, -self.i_limit, self.i_limit)
        out = self.kp * err + self.integral
        if self._prev_rates is not None and self.kd.any():
            out -= self.kd * (rates - self._prev_rates) / dt_s
        self._prev_rates = rates.copy()
        p_, q_, r_ = rates.tolist()
        jx, jy, jz = self.j.tolist()
        gyro = np.array([(jz - jy) * q_ * r_, (jx - jz) * r_ * p_, (jy - jx) * p_ * q_])
        return out + self.ke * rates + gyro


def attitude_rates(
    q_sp: np.ndarray, q: np.ndarray, gain_1_s: np.ndarray, max_rate_rad_s: np.ndarray
) -> np.ndarray:
    """Attitude P loop: body rates (3,) rad/s that turn attitude q (4,) towards q_sp (4,)."""
    q_conj = np.array([q[0], -q[1], -q[2], -q[3]])
    e = quat_multiply(q_conj, q_sp)
    if e[0] < 0.0:
        e = -e
    rates = 2.0 * gain_1_s * e[1:]
    return np.clip(rates, -max_rate_rad_s, max_rate_rad_s)


def quat_from_thrust_dir(z_body_ned: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Attitude (4,) whose body z axis is z_body_ned (3,) (unit, NED) with heading yaw_rad."""
    z = z_body_ned / np.linalg.norm(z_body_ned)
    x_c = np.array([np.cos(yaw_rad), np.sin(yaw_rad), 0.0])
    y = np.cross(z, x_c)
    ny = np.linalg.norm(y)
    y = np.array([-np.sin(yaw_rad), np.cos(yaw_rad), 0.0]) if ny < 1e-6 else y / ny
    x = np.cross(y, z)
    r = np.column_stack([x, y, z])  # body -> NED
    return _quat_from_matrix(r)


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    out = np.asarray(q)
    return out / np.linalg.norm(out)


@dataclass
class PositionGains:
    """Gains of the hold/land position loop (tuned for the paper's heavily damped airframe)."""

    pos_1_s: float = 0.8  # position error -> velocity setpoint
    vel_1_s: float = 2.0  # velocity error -> acceleration setpoint
    vel_i_1_s2: float = 0.4  # integral of velocity error (wind, mass mismatch)
    max_i_m_s2: float = 10.0  # its clamp (the paper's drag makes wind a large force)
    max_vel_xy_m_s: float = 1.0
    max_vel_z_m_s: float = 1.0
    max_tilt_rad: float = 0.7
    min_thrust: float = 0.05  # normalized, airborne
    att_gain_1_s: float = 4.0


class PositionController:
    """Hold a position (or descend at a rate): -> (normalized thrust, attitude quaternion)."""

    def __init__(self, p: VehicleParams, gains: PositionGains | None = None):
        self.p = p
        self.g = gains or PositionGains()
        self.vel_int = np.zeros(3)

    def reset(self) -> None:
        self.vel_int[:] = 0.0

    def update(
        self,
        pos_sp: np.ndarray,
        pos: np.ndarray,
        vel: np.ndarray,
        yaw_sp_rad: float,
        dt_s: float,
        descend_m_s: float | None = None,
    ) -> tuple[float, np.ndarray]:
        """Thrust (0..1) and attitude setpoint (4,); descend_m_s overrides the vertical loop."""
        g = self.g
        vel_sp = g.pos_1_s * (pos_sp - pos)
        h = np.linalg.norm(vel_sp[:2])
        if h > g.max_vel_xy_m_s:
            vel_sp[:2] *= g.max_vel_xy_m_s / h
        vel_sp[2] = np.clip(vel_sp[2], -g.max_vel_z_m_s, g.max_vel_z_m_s)
        if descend_m_s is not None:
            vel_sp[2] = descend_m_s
        err = vel_sp - vel
        self.vel_int = np.clip(
            self.vel_int + g.vel_i_1_s2 * err * dt_s, -g.max_i_m_s2, g.max_i_m_s2
        )
        acc_sp = g.vel_1_s * err + self.vel_int
        p = self.p
        drag = np.asarray(p.drag_n_s_m, dtype=float)
        # m a = -F z_b + m g e_d - K v  =>  -F z_b = m (a - g e_d) + K v
        f_vec = p.mass_kg * (acc_sp - np.array([0.0, 0.0, p.gravity_m_s2])) + drag * vel
        if f_vec[2] > -1e-3:  # never ask for downward thrust
            f_vec[2] = -1e-3
        # Limit the tilt: keep the vertical part, shrink the horizontal part.
        horiz = np.linalg.norm(f_vec[:2])
        max_h = -f_vec[2] * np.tan(g.max_tilt_rad)
        if horiz > max_h:
            f_vec[:2] *= max_h / horiz
        thrust_n = float(np.linalg.norm(f_vec))
        z_b = f_vec / thrust_n * -1.0
        q_sp = quat_from_thrust_dir(z_b, yaw_sp_rad)
        thrust = float(np.clip(thrust_n / p.max_thrust_n, g.min_thrust, 1.0))
        return thrust, q_sp
