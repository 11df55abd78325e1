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
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from offboard import scalar
from offboard.config import PidParams
from offboard.control.policy import Belief, Decision
from offboard.control.reference import Reference
from offboard.model import dynamics
from offboard.model.params import VehicleParams
from offboard.model.rotations import rotation_matrix

if TYPE_CHECKING:
    from offboard.estimation.disturbance import DisturbanceObserver


def _ned_gains(horizontal_vertical: tuple[float, float]) -> np.ndarray:
    """(north/east, down) gains -> (3,) per NED axis."""
    h, v = horizontal_vertical
    return np.array([h, h, v])


class CascadedPid:
    """The baseline's loops with their state (integrator, derivative filter, last time); a
    ``Policy`` on the belief's mean state."""

    backend = "numpy"  # no rollouts: its filter runs the numpy step and numba is never loaded

    def __init__(self, vehicle: VehicleParams, params: PidParams) -> None:
        self.vehicle = vehicle
        self.params = params
        self._lo, self._hi = vehicle.input_limits
        self._kp = _ned_gains(params.pos_gain)
        self._kv = _ned_gains(params.vel_p)
        self._ki = _ned_gains(params.vel_i)
        self._kd = _ned_gains(params.vel_d)
        self._katt = np.asarray(params.att_gain, dtype=float)
        self._drag_over_m = np.asarray(vehicle.drag_n_s_m, dtype=float) / vehicle.mass_kg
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
        R = rotation_matrix(state[None, dynamics.ATT])[0]
        up_body = -R[:, 2]
        thrust = scalar.clip(float(thrust_vec @ up_body), pr.thrust_min, pr.thrust_max)
        rates = self._attitude_rates(R, thrust_vec)
        u = np.array([thrust, *rates])
        return np.minimum(np.maximum(u, self._lo), self._hi)

    def _velocity_setpoint(self, pos_err: np.ndarray) -> np.ndarray:
        pr = self.params
        v = self._kp * pos_err
        horiz = math.hypot(v[0], v[1])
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
        horiz = math.hypot(f[0], f[1])
        horiz_max = min(up * math.tan(pr.tilt_max_rad), math.sqrt(pr.thrust_max**2 - up * up))
        if horiz > horiz_max:
            scale = horiz_max / horiz
            f[0] *= scale
            f[1] *= scale
            limited = True
        f[2] = -up
        return f, limited

    def _attitude_rates(self, R: np.ndarray, thrust_vec: np.ndarray) -> np.ndarray:
        """Body rates (3,) rad/s from the rotation error to the attitude with body up along
        thrust_vec and heading yaw_rad (the geometric error of Lee et al., PX4's P law)."""
        z_des = -thrust_vec / math.sqrt(thrust_vec.dot(thrust_vec))  # body down axis, NED
        psi = self.params.yaw_rad
        x_c = (math.cos(psi), math.sin(psi), 0.0)
        y_des = np.array(scalar.cross(z_des.tolist(), x_c))
        y_des /= math.sqrt(y_des.dot(y_des))
        x_des = np.array(scalar.cross(y_des.tolist(), z_des.tolist()))
        R_des = np.array([x_des, y_des, z_des]).T.copy()  # np.column_stack's C-ordered (3, 3)
        e = 0.5 * (R_des.T @ R - R.T @ R_des)
        e_vee = np.array([e[2, 1], e[0, 2], e[1, 0]])
        return -self._katt * e_vee
