"""The paper's linear discrete model (eqs. 12-14), taken literally: a double integrator.

State x = [z; v; theta; omega] (12,): position m, velocity m/s, attitude rad, body rate rad/s,
in the paper's frame (x forward, y, z up). Input u = [a; alpha] (6,): acceleration m/s^2 and
angular acceleration rad/s^2, applied directly (gravity, thrust and drag are not in the model:
a is the net acceleration). One step of Delta seconds:

    x_{k+1} = Phi x_k + Gamma u_k,  Phi = [[I, Delta I, 0, 0], [0, I, 0, 0],
                                           [0, 0, I, Delta I], [0, 0, 0, I]],
    Gamma = [[Delta^2/2 I, 0], [Delta I, 0], [0, Delta^2/2 I], [0, Delta I]].

The paper prints the top-left block of Gamma as a scalar Delta^2/2 and the block below as
Delta_3: both are read as the diagonal blocks they must be for eq. 12 to type-check. This
module is a research mode (``offboard simulate --model paper-linear``), not on the hot path of
the flying controllers.
"""

from __future__ import annotations

import numpy as np

NX = 12
NU = 6
POS = slice(0, 3)
VEL = slice(3, 6)


def transition(dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi (12, 12), Gamma (12, 6)) of eq. 13-14 for the sampling time dt_s s."""
    eye = np.eye(3)
    phi = np.eye(NX)
    phi[0:3, 3:6] = dt_s * eye
    phi[6:9, 9:12] = dt_s * eye
    gamma = np.zeros((NX, NU))
    gamma[0:3, 0:3] = 0.5 * dt_s**2 * eye
    gamma[3:6, 0:3] = dt_s * eye
    gamma[6:9, 3:6] = 0.5 * dt_s**2 * eye
    gamma[9:12, 3:6] = dt_s * eye
    return phi, gamma


class LinearModel:
    """Eq. 12 for a batch: ``step(x (M, 12), u (M, 6)) -> (M, 12)``."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self.phi, self.gamma = transition(dt_s)
        self._phi_t = np.ascontiguousarray(self.phi.T)
        self._gamma_t = np.ascontiguousarray(self.gamma.T)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(x @ self._phi_t + u @ self._gamma_t)


def point_mass_step(
    pos_m: np.ndarray, vel_m_s: np.ndarray, accel_m_s2: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """The truth of the literal mode: a point mass (3,) under acceleration accel_m_s2 (3,) held
    for dt_s (exact for a constant acceleration, the translational rows of eq. 12)."""
    return pos_m + dt_s * vel_m_s + 0.5 * dt_s**2 * accel_m_s2, vel_m_s + dt_s * accel_m_s2
