"""The stub's world noise (sitl_stub.sensors.Environment): xi, then the shared Wind model."""

from __future__ import annotations

import math

import numpy as np

from offboard.sim.disturbances import Wind
from sitl_stub.sensors import Environment

VAR = (0.03, 0.03, 0.03, 0.001, 0.001, 0.001)


def test_environment_draws_xi_then_the_headless_worlds_gust() -> None:
    env = Environment(np.random.default_rng(9), VAR, 0.01, (1.0, -0.5, 0.0), 0.5, 2.0)
    rng = np.random.default_rng(9)
    wind = Wind((1.0, -0.5, 0.0), (0.5, 0.5, 0.25), 2.0, 0.01, rng)
    std = np.sqrt(VAR)
    for _ in range(200):
        d = env.advance()
        xi = rng.standard_normal(6) * std
        assert np.array_equal(d.wind_ned_m_s, wind.current)
        assert np.array_equal(d.accel_ned_m_s2, xi[:3])
        assert np.array_equal(d.ang_accel_frd_rad_s2, xi[3:])
        wind.advance()


def test_gust_option_is_std_g_horizontally_and_half_vertically() -> None:
    n, dt, tau, g = 50_000, 0.01, 0.05, 0.4
    env = Environment(np.random.default_rng(3), (0.0,) * 6, dt, (0.0, 2.0, 0.0), g, tau)
    w = np.array([env.advance().wind_ned_m_s for _ in range(n)])
    a = math.exp(-dt / tau)
    rel_se = math.sqrt((1 + a**2) / (1 - a**2) / (2 * n))
    assert np.all(np.abs(w.std(axis=0) / np.array([g, g, g / 2]) - 1.0) < 5 * rel_se)
    assert abs(w[:, 1].mean() - 2.0) < 5 * g * math.sqrt((1 + a) / (1 - a) / n)


def test_no_gust_is_the_steady_wind() -> None:
    env = Environment(np.random.default_rng(3), VAR, 0.01, (1.0, 0.0, -0.2))
    for _ in range(10):
        assert np.array_equal(env.advance().wind_ned_m_s, [1.0, 0.0, -0.2])
