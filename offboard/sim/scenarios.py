"""The named flights of ``offboard compare``: where to fly, for how long, and in what world.

Every scenario starts at rest, hovering at the origin, with the paper's noise (Sigma_v, Sigma_w);
the World adds what the controller's model does not know (docs/benchmarks.md states them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from offboard.config import PAPER_TARGET_NED_M
from offboard.sim.world import World

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Scenario:
    """A flight: target and start in local NED m, duration s, and the World."""

    name: str
    description: str
    target_ned_m: Vec3 = PAPER_TARGET_NED_M
    start_ned_m: Vec3 = (0.0, 0.0, 0.0)
    duration_s: float = 20.0
    world: World = field(default_factory=World)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("paper", "the paper's flight: origin to (20, 0, -5) NED m, its noise"),
        Scenario(
            "wind",
            "paper flight in a steady 3 m/s crosswind from the west (blowing east) plus gusts "
            "of 0.5 m/s std (0.25 m/s vertical, turbulence intensity 17 %), time constant 2 s",
            world=World(wind_ned_m_s=(0.0, 3.0, 0.0), gust_std_m_s=(0.5, 0.5, 0.25)),
        ),
        Scenario(
            "mismatch",
            "paper flight with the vehicle 20 % heavier than the controller's model",
            world=World(mass_factor=1.2),
        ),
        Scenario(
            "lossy",
            "paper flight with 20 % of telemetry samples lost and 30 ms latency",
            world=World(telemetry_loss=0.2, latency_s=0.03),
        ),
        Scenario(
            "envelope",
            "the fault envelope of sitl-stub --drop 0.3 --latency-ms 100 --duplicate 0.1 (issue "
            "12): 30 % of samples lost and 200 ms from a sample to the command answering it "
            "acting (100 ms each way); duplicates are not newer, so the controller drops them",
            duration_s=25.0,
            world=World(telemetry_loss=0.3, latency_s=0.2),
        ),
        Scenario(
            "far",
            "origin to (40, 24, -18) NED m: 50 m away in 3-D, climbing 18 m",
            target_ned_m=(40.0, 24.0, -18.0),
            duration_s=40.0,
        ),
    )
}
