"""Resampling schemes (unbiasedness) and the effective sample size of eq. 20."""

from __future__ import annotations

import numpy as np
import pytest

from offboard.estimation.resampling import SCHEMES, ess, normalized_weights, scheme_draws


def test_ess_is_m_for_equal_weights_and_one_for_one_hot() -> None:
    m = 17
    assert ess(np.full(m, 1 / m)) == pytest.approx(m)
    w = np.zeros(m)
    w[5] = 1.0
    assert ess(w) == pytest.approx(1.0)


def test_normalized_weights_is_stable_for_huge_log_weights() -> None:
    w = normalized_weights(np.array([-1e6, -1e6 + 1.0, -1e6 + 2.0]))
    np.testing.assert_allclose(w, np.exp([0, 1, 2]) / np.exp([0, 1, 2]).sum())


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_resampling_is_unbiased(name: str) -> None:
    rng = np.random.default_rng(11)
    m = 12
    w = rng.dirichlet(np.full(m, 0.7))
    draws = 4000
    counts = np.empty((draws, m))
    for i in range(draws):
        idx = SCHEMES[name](w, rng)
        assert idx.shape == (m,) and idx.min() >= 0 and idx.max() < m
        counts[i] = np.bincount(idx, minlength=m)
    mean = counts.mean(axis=0)
    # Offspring counts have expectation M w; the mean of 4000 draws is within 4 standard
    # errors (floored for schemes whose counts barely vary) for every particle.
    se = counts.std(axis=0) / np.sqrt(draws)
    assert np.all(np.abs(mean - m * w) <= 4 * np.maximum(se, 1e-3)), (mean, m * w)


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_resampling_one_hot_copies_that_particle(name: str) -> None:
    w = np.zeros(9)
    w[4] = 1.0
    assert np.all(SCHEMES[name](w, np.random.default_rng(0)) == 4)


def test_stratified_counts_vary_less_than_multinomial() -> None:
    # Stratification never increases the offspring-count variance over multinomial draws.
    rng = np.random.default_rng(2)
    w = rng.dirichlet(np.ones(10))
    var = {}
    for name, f in SCHEMES.items():
        c = np.array([np.bincount(f(w, rng), minlength=10) for _ in range(2000)])
        var[name] = c.var(axis=0).sum()
    assert var["stratified"] < var["multinomial"]


@pytest.mark.parametrize("name", ["systematic", "stratified", "multinomial"])
def test_scheme_draws_are_what_the_scheme_takes(name: str) -> None:
    a, b = np.random.default_rng(4), np.random.default_rng(4)
    SCHEMES[name](np.full(7, 1 / 7), a)
    scheme_draws(name, b, 7)
    assert a.bit_generator.state == b.bit_generator.state  # the same draws were taken
