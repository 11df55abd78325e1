"""offboard.sim.disturbances.Wind: the headless world's gust, number for number."""

from __future__ import annotations

import math

import numpy as np

from offboard.sim.disturbances import Wind


def _simulate_lines(
    steady: tuple[float, float, float],
    gust_std_m_s: tuple[float, float, float],
    tau: float,
    dt: float,
    rng: np.random.Generator,
    steps: int,
) -> np.ndarray:
    """The gust lines of offboard.simulate.simulate() as written there -> wind (steps, 3)."""
    gust_decay = math.exp(-dt / tau)
    gust_drive = np.asarray(gust_std_m_s) * math.sqrt(1.0 - gust_decay**2)
    gust = rng.standard_normal(3) * np.asarray(gust_std_m_s)
    steady_wind = np.asarray(steady, dtype=float)
    wind = np.empty((steps, 3))
    for k in range(steps):
        wind[k] = steady_wind + gust
        rng.standard_normal(6)  # the process noise drawn in between, as in simulate()
        gust = gust * gust_decay + gust_drive * rng.standard_normal(3)
    return wind


def _wind_class(
    steady: tuple[float, float, float],
    gust_std_m_s: tuple[float, float, float],
    tau: float,
    dt: float,
    rng: np.random.Generator,
    steps: int,
) -> np.ndarray:
    w = Wind(steady, gust_std_m_s, tau, dt, rng)
    wind = np.empty((steps, 3))
    for k in range(steps):
        wind[k] = w.current
        rng.standard_normal(6)
        w.advance()
    return wind


def test_wind_reproduces_the_headless_world_bit_for_bit() -> None:
    for std in ((0.5, 0.5, 0.25), (0.0, 0.0, 0.0), (1.0, 0.3, 0.0)):
        args = ((0.0, 3.0, -0.5), std, 0.2, 0.01)
        ref_rng, rng = np.random.default_rng(42), np.random.default_rng(42)
        expected = _simulate_lines(*args, ref_rng, 500)
        got = _wind_class(*args, rng, 500)
        assert np.array_equal(got, expected)
        assert rng.bit_generator.state == ref_rng.bit_generator.state  # same draws, same count


def test_zero_gust_still_draws() -> None:
    rng = np.random.default_rng(1)
    w = Wind((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0, 0.01, rng)
    assert np.array_equal(w.advance(), [1.0, 0.0, 0.0])
    ref = np.random.default_rng(1)
    ref.standard_normal(6)
    assert rng.bit_generator.state == ref.bit_generator.state


def test_gust_is_stationary_with_the_stated_std_and_correlation() -> None:
    """AR(1) with decay a = exp(-dt/tau): std gust_std on each axis, lag-1 correlation a."""
    n, dt, tau = 100_000, 0.01, 0.05
    std = np.array([0.5, 0.5, 0.25])
    steady = np.array([0.0, 3.0, 0.0])
    w = Wind(steady, std, tau, dt, np.random.default_rng(7))
    gust = np.empty((n, 3))
    for k in range(n):
        gust[k] = w.current - steady
        w.advance()
    a = math.exp(-dt / tau)
    # sample std of an AR(1): relative standard error sqrt((1 + a^2) / (1 - a^2) / (2 n))
    rel_se = math.sqrt((1 + a**2) / (1 - a**2) / (2 * n))
    assert np.all(np.abs(gust.std(axis=0) / std - 1.0) < 5 * rel_se)
    # mean: standard error std * sqrt((1 + a) / (1 - a) / n)
    mean_se = std * math.sqrt((1 + a) / (1 - a) / n)
    assert np.all(np.abs(gust.mean(axis=0)) < 5 * mean_se)
    lag1 = [np.corrcoef(gust[:-1, i], gust[1:, i])[0, 1] for i in range(3)]
    assert np.all(np.abs(np.array(lag1) - a) < 5 * math.sqrt((1 - a**2) / n))
