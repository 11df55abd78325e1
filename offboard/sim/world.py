"""The headless world: how the simulated truth departs from what the controller believes."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class World:
    """How the simulated world departs from what the controller believes (all off by default).

    wind_ned_m_s: steady wind, m/s NED; gust_std_m_s (3,) and gust_time_constant_s: a
    first-order (Ornstein-Uhlenbeck) gust on top, stationary std m/s per axis. The wind acts
    through the translational drag K of eq. 3, on the air-relative velocity.
    mass_factor: true mass / the mass the controller's model has.
    telemetry_loss: probability that a sample never arrives; latency_s: delay of each sample
    (rounded to whole steps of dt_s), stamped with its measurement time as MAVLink's are.
    """

    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_time_constant_s: float = 2.0
    mass_factor: float = 1.0
    telemetry_loss: float = 0.0
    latency_s: float = 0.0
