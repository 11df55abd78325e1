"""Cascaded PID baseline of the kind PX4 flies: position -> velocity -> acceleration ->
attitude and collective thrust -> body rates.

It acts on one state estimate (12,) (the particle filter's weighted mean, the same filter the
PF-MPC controllers use) and emits the same command as they do: collective thrust 0..1 and body
rates p, q, r rad/s. Loops, in PX4's order (PositionControl.cpp, AttitudeControl.cpp):

1. position P: v_sp = K_p (r - p), limited to the horizontal and up/down speed limits;
2. velocity PID: a_sp = K_v (v_sp - v) + K_i int(v_sp - v) - K_d dv/dt (+ drag feed-forward);
3. thrust vector f = m (a_sp - g) / F_max, tilt-limited, vertical thrust kept first when the
   vector exceeds thrust_max; collective = f projected on the current body up axis;
4. attitude P on the rotation error between the current and the desired attitude (thrust
   along f, heading yaw_rad), giving body rates, clipped to the vehicle's rate limits.
Time is the observation's; the integrator and the derivative filter advance by the elapsed time.
The arithmetic is Python's floats in written orders (no BLAS), sin/cos/tan from
``offboard.model.scalar_kernel``: the same commands on every CPU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from offboard import scalar
from offboard.config import PidParams
from offboard.control.policy import Belief, Decision
from offboard.control.reference import Reference
from offboard.model import dynamics
from offboard.model import scalar_kernel as sk
from offboard.model.params import VehicleParams

if TYPE_CHECKING:
    from offboard.estimation.disturbance import DisturbanceObserver


def _ned_gains(horizontal_vertical: tuple[float, float]) -> np.ndarray:
    """(north/east, down) gains -> (3,) per NED axis."""
    h, v = horizontal_vertical
    return np.array([h, h, v])


class CascadedPid:
    """The baseline's loops with their state (integrator, derivative filter, last time); a
    ``Policy`` on the belief's mean state."""

    def __init__(self, vehicle: VehicleParams, params: PidParams, backend: str = "numpy") -> None:
        self.backend = backend  # no rollouts: the backend of the filter it acts on
        self.vehicle = vehicle
        self.params = params
        self._lo, self._hi = vehicle.input_limits
        self._kp = _ned_gains(params.pos_gain)
        self._kv = _ned_gains(params.vel_p)
        self._ki = _ned_gains(params.vel_i)
        self._kd = _ned_gains(params.vel_d)
        self._katt = np.asarray(params.att_gain, dtype=float)
        self._drag_over_m = np.asarray(vehicle.drag_n_s_m, dtype=float) / vehicle.mass_kg
        self._tan_tilt = sk.tan(params.tilt_max_rad)
        self._heading = (sk.cos(params.yaw_rad), sk.sin(params.yaw_rad), 0.0)
        self.integral_m_s2 = np.zeros(3)
        self._accel_lp_m_s2 = np.zeros(3)
        self._vel_prev: np.ndarray | None = None
        self._t_prev: float | None = None

    def act(self, belief: Belief, reference: Reference, t_s: float) -> Decision:
        """``command`` on the belief's mean state towards the reference's target."""
        return Decision(self.command(belief.mean, reference.target_ned_m, t_s))

    def disturbance_observer(self) -> DisturbanceObserver | None:
        """None: the integrator takes up a steady push."""
        return None

    def command(self, state: np.ndarray, target_ned_m: np.ndarray, t_s: float) -> np.ndarray:
        """Input (4,) [thrust 0..1, p, q, r rad/s] for the estimated state (12,) at time t_s."""
        pr = self.params
        dt = 0.0 if self._t_prev is None else max(t_s - self._t_prev, 0.0)
        self._t_prev = t_s
        pos = state[dynamics.POS]
        vel = state[dynamics.VEL]
        v_sp = self._velocity_setpoint(target_ned_m - pos)
        err = v_sp - vel
        if dt > 0.0 and self._vel_prev is not None:
            # Derivative on the measured velocity (not on the error: no kick on setpoint jumps).
            a = min(dt / (pr.vel_d_time_constant_s + dt), 1.0)
            self._accel_lp_m_s2 += a * ((vel - self._vel_prev) / dt - self._accel_lp_m_s2)
        self._vel_prev = vel.copy()
        a_sp = self._kv * err + self.integral_m_s2 - self._kd * self._accel_lp_m_s2
        if pr.drag_feedforward:
            a_sp = a_sp + self._drag_over_m * vel
        thrust_vec, saturated = self._thrust_vector(a_sp)
        if dt > 0.0:
            # Anti-windup: integrate only while the thrust vector is not limited.
            grow = self._ki * err * dt
            lim = pr.integrator_limit_m_s2
            held = self.integral_m_s2.tolist()
            grown = []
            for g, i in zip(grow.tolist(), held, strict=True):
                if saturated and scalar.sign(g) == scalar.sign(i):
                    g = 0.0
                grown.append(scalar.clip(i + g, -lim, lim))
            self.integral_m_s2 = np.array(grown)
        R = _rotation_columns(state[dynamics.ATT].tolist())
        f = thrust_vec.tolist()
        up_along = -_dot3(f, R[2])  # f projected on the body up axis, -(R's third column)
        thrust = scalar.clip(up_along, pr.thrust_min, pr.thrust_max)
        rates = self._attitude_rates(R, thrust_vec)
        u = np.array([thrust, *rates])
        return np.minimum(np.maximum(u, self._lo), self._hi)

    def _velocity_setpoint(self, pos_err: np.ndarray) -> np.ndarray:
        pr = self.params
        v = self._kp * pos_err
        horiz = sk.hypot(float(v[0]), float(v[1]))
        if horiz > pr.vel_max_m_s:
            v[:2] *= pr.vel_max_m_s / horiz
        v[2] = min(max(v[2], -pr.vel_up_max_m_s), pr.vel_down_max_m_s)
        return v

    def _thrust_vector(self, a_sp: np.ndarray) -> tuple[np.ndarray, bool]:
        """Normalized thrust vector (3,) NED (pointing up for hover) and whether it was limited."""
        pr = self.params
        v = self.vehicle
        f = (a_sp - np.array([0.0, 0.0, v.gravity_m_s2])) * (v.mass_kg / v.max_thrust_n)
        limited = False
        # Never ask for downward or less than minimum thrust: keep at least thrust_min upwards.
        up = -f[2]
        if up < pr.thrust_min:
            up, limited = pr.thrust_min, True
        if up > pr.thrust_max:
            up, limited = pr.thrust_max, True
        horiz = sk.hypot(float(f[0]), float(f[1]))
        horiz_max = min(up * self._tan_tilt, math.sqrt(pr.thrust_max**2 - up * up))
        if horiz > horiz_max:
            scale = horiz_max / horiz
            f[0] *= scale
            f[1] *= scale
            limited = True
        f[2] = -up
        return f, limited

    def _attitude_rates(self, R: list[list[float]], thrust_vec: np.ndarray) -> np.ndarray:
        """Body rates (3,) rad/s from the rotation error to the attitude with body up along
        thrust_vec and heading yaw_rad (the geometric error of Lee et al., PX4's P law); R: the
        current rotation's columns (``_rotation_columns``)."""
        f = thrust_vec.tolist()
        norm = math.sqrt(_dot3(f, f))
        z_des = [-f[0] / norm, -f[1] / norm, -f[2] / norm]  # body down axis, NED
        y_cross = scalar.cross(z_des, self._heading)
        norm = math.sqrt(_dot3(y_cross, y_cross))
        y_des = [y_cross[0] / norm, y_cross[1] / norm, y_cross[2] / norm]
        x_des = scalar.cross(y_des, z_des)
        # e = (R_des^T R - R^T R_des) / 2, its vee; R_des's columns are x_des, y_des, z_des.
        e21 = 0.5 * (_dot3(z_des, R[1]) - _dot3(R[2], y_des))
        e02 = 0.5 * (_dot3(x_des, R[2]) - _dot3(R[0], z_des))
        e10 = 0.5 * (_dot3(y_des, R[0]) - _dot3(R[1], x_des))
        return -self._katt * np.array([e21, e02, e10])


def _dot3(a: Sequence[float], b: Sequence[float]) -> float:
    """a . b of two 3-vectors, (a0 b0 + a1 b1) + a2 b2."""
    return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]


def _rotation_columns(euler_rad: list[float]) -> list[list[float]]:
    """The columns of R (eq. 1, body FRD -> local NED) of (roll, pitch, yaw) rad, each a list
    of its three NED components (rotations.rotation_matrix's products)."""
    sr, sp, sy = (sk.sin(a) for a in euler_rad)
    cr, cp, cy = (sk.cos(a) for a in euler_rad)
    return [
        [cy * cp, sy * cp, -sp],
        [cy * sp * sr - sy * cr, sy * sp * sr + cy * cr, cp * sr],
        [cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr],
    ]
