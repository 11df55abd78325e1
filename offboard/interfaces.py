"""What flows into and out of a controller: observations and commands, in MAVLink's frames.

Times are vehicle times in seconds (time_boot_ms / 1000 of the telemetry), never the wall clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from offboard.control.plan import PlanView


@dataclass(frozen=True)
class Observation:
    """One telemetry sample.

    t_s: vehicle time, s. pos_ned_m: (3,) local NED position, m (LOCAL_POSITION_NED x, y, z).
    euler_rad: (3,) roll, pitch, yaw, rad (ATTITUDE), or None when not measured.
    rates_frd_rad_s: (3,) body rates p, q, r, rad/s (ATTITUDE rollspeed...), or None.
    vel_ned_m_s: (3,) reported velocity, m/s, or None (kept for records; the filter estimates it).
    """

    t_s: float
    pos_ned_m: np.ndarray
    euler_rad: np.ndarray | None = None
    rates_frd_rad_s: np.ndarray | None = None
    vel_ned_m_s: np.ndarray | None = None


@dataclass(frozen=True)
class Command:
    """What SET_ATTITUDE_TARGET with type_mask 128 carries.

    t_s: the vehicle time of the observation it answers, s. thrust: collective, 0..1.
    rates_frd_rad_s: (3,) body rates p, q, r, rad/s.
    """

    t_s: float
    thrust: float
    rates_frd_rad_s: np.ndarray

    def is_finite(self) -> bool:
        return bool(np.isfinite(self.thrust) and np.all(np.isfinite(self.rates_frd_rad_s)))


@runtime_checkable
class CommandSource(Protocol):
    """What the live loop needs: a command per observation, and a hover fallback. No I/O, no
    wall clock; time comes from the observations."""

    def update(self, obs: Observation) -> Command:
        """Consume one observation and return the command to send now."""
        ...

    def hover_command(self, t_s: float) -> Command:
        """A level hover command (the safe fallback)."""
        ...


@runtime_checkable
class Controller(CommandSource, Protocol):
    """A controller core as replay, simulate and bench use it: a ``CommandSource`` plus the
    filter's view (``estimate``, ``ess``, ``disturbance_estimate``), the last planning step
    (``last_plan``, None for policies that do not plan) and the counters.
    """

    def estimate(self) -> np.ndarray:
        """Weighted mean state (12,) of the filter (``offboard.model.dynamics`` layout)."""
        ...

    @property
    def ess(self) -> float:
        """Effective sample size N_eff of the filter after the last update."""
        ...

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """Estimated unmodelled acceleration (3,) m/s^2 NED; zeros when the policy has none."""
        ...

    @property
    def last_plan(self) -> PlanView | None:
        """The planning step behind the last command, or None."""
        ...

    @property
    def steps(self) -> int:
        """Observations the policy acted on."""
        ...

    @property
    def rejected_observations(self) -> int:
        """Observations dropped: non-finite, or not newer than the last."""
        ...

    @property
    def nan_commands(self) -> int:
        """Non-finite inputs replaced by hover."""
        ...

    @property
    def filter_resets(self) -> int:
        """Filter re-initializations after gaps longer than max_gap_s."""
        ...

    @property
    def filter_resamples(self) -> int:
        """Resampling steps of the filter."""
        ...
