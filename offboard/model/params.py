"""Vehicle parameters in the paper's symbols, SI units.

Values the paper gives (Shimada & Nishida, sec. IV-A) are the defaults; the thrust constant ``b``,
the drag-torque constant ``k``, the maximum rotor speed and the rate-loop time constant are not in
the paper and are chosen in ``docs/paper.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the quadcopter (paper symbols in brackets)."""

    mass_kg: float = 0.420  # [m]
    inertia_kg_m2: Vec3 = (5.136e-3, 5.136e-3, 10.16e-3)  # [Ixx, Iyy, Izz]
    arm_length_m: float = 0.21  # [d]
    drag_n_s_m: Vec3 = (1.0, 1.0, 1.0)  # [K], translational drag, N per m/s
    rot_drag_n_m_s: Vec3 = (1.0, 1.0, 1.0)  # [Ke], rotational drag, N m per rad/s
    gravity_m_s2: float = 9.807  # [g]
    thrust_coeff_n_s2: float = 2.06e-6  # [b], N per (rad/s)^2 (not in the paper)
    torque_coeff_n_m_s2: float = 3.3e-8  # [k], N m per (rad/s)^2 (not in the paper)
    max_rotor_speed_rad_s: float = 1000.0  # s_max (not in the paper)
    rate_time_constant_s: float = 0.05  # first-order inner rate loop (not in the paper)
    motor_time_constant_s: float = 0.02  # rotor speed lag; the stub vehicle flies it
    # Command limits: the rates this airframe sustains at hover against Ke (docs/paper.md).
    max_rate_rad_s: Vec3 = (0.4, 0.4, 0.05)

    def __post_init__(self) -> None:
        positive = {
            "mass_kg": self.mass_kg,
            "arm_length_m": self.arm_length_m,
            "gravity_m_s2": self.gravity_m_s2,
            "thrust_coeff_n_s2": self.thrust_coeff_n_s2,
            "torque_coeff_n_m_s2": self.torque_coeff_n_m_s2,
            "max_rotor_speed_rad_s": self.max_rotor_speed_rad_s,
            "rate_time_constant_s": self.rate_time_constant_s,
            "motor_time_constant_s": self.motor_time_constant_s,
        }
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"vehicle.{name} must be a positive number, got {value!r}")
        for name in ("inertia_kg_m2", "max_rate_rad_s"):
            if not all(np.isfinite(v) and v > 0 for v in getattr(self, name)):
                raise ValueError(f"vehicle.{name} must be positive numbers")
        for name in ("drag_n_s_m", "rot_drag_n_m_s"):
            if not all(np.isfinite(v) and v >= 0 for v in getattr(self, name)):
                raise ValueError(f"vehicle.{name} must be non-negative numbers")

    @property
    def max_rotor_thrust_n(self) -> float:
        """Thrust of one rotor at s_max, N (eq. 2)."""
        return self.thrust_coeff_n_s2 * self.max_rotor_speed_rad_s * self.max_rotor_speed_rad_s

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust at full throttle, N: normalized thrust 1.0 maps to this."""
        return 4.0 * self.max_rotor_thrust_n

    @property
    def hover_thrust(self) -> float:
        """Normalized collective thrust that balances gravity, 0..1."""
        return self.mass_kg * self.gravity_m_s2 / self.max_thrust_n

    @cached_property
    def input_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high), each (4,): the command box [thrust 0..1, rates +-max_rate_rad_s]."""
        rates = np.asarray(self.max_rate_rad_s, dtype=float)
        return np.array([0.0, *(-rates)]), np.array([1.0, *rates])

    @cached_property
    def allocation(self) -> np.ndarray:
        """A of eq. 7 (4, 4): rotor speeds squared (rad/s)^2 -> [F N, tau_x, tau_y, tau_z N m]."""
        b, k, d = self.thrust_coeff_n_s2, self.torque_coeff_n_m_s2, self.arm_length_m
        return np.array(
            [
                [b, b, b, b],
                [0.0, -d * b, 0.0, d * b],
                [-d * b, 0.0, d * b, 0.0],
                [-k, k, -k, k],
            ]
        )

    @cached_property
    def allocation_inv(self) -> np.ndarray:
        """A^-1 of eq. 9, shape (4, 4), the same bits on every machine (``inverse``)."""
        return inverse(self.allocation)

    @cached_property
    def inertia(self) -> np.ndarray:
        """Diagonal of J (eq. 5), shape (3,), kg m^2."""
        return np.asarray(self.inertia_kg_m2, dtype=float)


def thrust_coeff_for_hover(
    mass_kg: float, gravity_m_s2: float, max_rotor_speed_rad_s: float, hover_thrust: float
) -> float:
    """The thrust constant b (N per (rad/s)^2) that makes normalized thrust ``hover_thrust``
    (0..1) balance ``mass_kg`` under ``gravity_m_s2`` with four rotors at most
    ``max_rotor_speed_rad_s``: b = m g / (4 hover s_max^2). The inverse of
    ``VehicleParams.hover_thrust``; raises ValueError naming ``vehicle.hover_thrust``."""
    if not (np.isfinite(hover_thrust) and 0.0 < hover_thrust < 1.0):
        raise ValueError(f"vehicle.hover_thrust must be within (0, 1), got {hover_thrust!r}")
    return (
        mass_kg
        * gravity_m_s2
        / (4.0 * hover_thrust * max_rotor_speed_rad_s * max_rotor_speed_rad_s)
    )


def inverse(a: np.ndarray) -> np.ndarray:
    """The inverse (n, n) of the square matrix a by Gauss-Jordan elimination with partial
    pivoting on Python floats: IEEE operations in a written order, the same bits on every
    machine (numpy's ``linalg.inv`` is LAPACK's, whose BLAS kernels differ per CPU)."""
    n = len(a)
    m = [
        [float(v) for v in row] + [1.0 if i == j else 0.0 for j in range(n)]
        for i, row in enumerate(np.asarray(a, dtype=float).tolist())
    ]
    for c in range(n):
        r = max(range(c, n), key=lambda i: abs(m[i][c]))
        if m[r][c] == 0.0:
            raise ValueError("the matrix is singular")
        m[c], m[r] = m[r], m[c]
        inv_pivot = 1.0 / m[c][c]
        m[c] = [v * inv_pivot for v in m[c]]
        for i in range(n):
            if i != c and m[i][c] != 0.0:
                f = m[i][c]
                m[i] = [v - f * w for v, w in zip(m[i], m[c], strict=True)]
    return np.array([row[n:] for row in m])
