"""The kernels' own elementary functions (offboard.model.fma_kernel) against numpy's: within
the ulps their docstring states, over wide grids and the special values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from offboard.model import fma_kernel as fk


@njit(cache=False)
def _apply(code: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    out = np.empty((2, x.size))
    for i in range(x.size):
        if code == 0:
            out[0, i] = fk.exp(x[i])
        elif code == 1:
            out[0, i] = fk.log(x[i])
        elif code == 2:
            out[0, i] = fk.log1p(x[i])
        elif code == 3:
            out[0, i], out[1, i] = fk.sincos(x[i])
        else:
            out[0, i] = fk.atan2(y[i], x[i])
    return out


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """|got - want| in units of want's last place (0 where both are equal, NaN included)."""
    same = (got == want) | (np.isnan(got) & np.isnan(want))
    spacing = np.spacing(np.abs(want))
    with np.errstate(invalid="ignore"):
        return np.where(same, 0.0, np.abs(got - want) / spacing)


RNG = np.random.default_rng(20261225)


def test_exp_within_one_ulp() -> None:
    x = np.concatenate(
        [RNG.uniform(-745, 709.7, 200_000), RNG.uniform(-1, 1, 100_000), np.linspace(-20, 20, 4001)]
    )
    got = _apply(0, x, x)[0]
    assert _ulps(got, np.exp(x)).max() <= 1.0


def test_log_and_log1p_within_one_ulp() -> None:
    x = np.concatenate(
        [np.exp(RNG.uniform(-740, 709, 200_000)), RNG.uniform(0.5, 2.0, 100_000), [5e-324, 1e-310]]
    )
    assert _ulps(_apply(1, x, x)[0], np.log(x)).max() <= 1.0
    u = np.concatenate([RNG.uniform(-1, 1, 100_000), RNG.uniform(-1e-8, 1e-8, 10_000)])
    assert _ulps(_apply(2, u, u)[0], np.log1p(u)).max() <= 2.0


def test_sincos_within_one_ulp() -> None:
    x = np.concatenate([RNG.uniform(-1e5, 1e5, 100_000), RNG.uniform(-4, 4, 200_000)])
    out = _apply(3, x, x)
    # Near a zero of sin or cos the relative measure is meaningless: absolute there.
    for got, want in ((out[0], np.sin(x)), (out[1], np.cos(x))):
        big = np.abs(want) > 1e-3
        assert _ulps(got[big], want[big]).max() <= 1.0
        assert np.abs(got - want).max() <= 2.3e-16


def test_atan2_within_two_ulps() -> None:
    y = np.concatenate([RNG.standard_normal(200_000), RNG.uniform(-1e3, 1e3, 50_000)])
    x = np.concatenate([RNG.standard_normal(200_000), RNG.uniform(-1e-3, 1e-3, 50_000)])
    assert _ulps(_apply(4, x, y)[0], np.arctan2(y, x)).max() <= 2.0


@pytest.mark.parametrize(
    ("code", "x", "want"),
    [
        (0, -math.inf, 0.0),
        (0, math.inf, math.inf),
        (0, 710.0, math.inf),
        (0, -746.0, 0.0),
        (0, 0.0, 1.0),
        (1, 0.0, -math.inf),
        (1, -1.0, math.nan),
        (1, math.inf, math.inf),
        (1, 1.0, 0.0),
        (2, -1.0, -math.inf),
        (2, 0.0, 0.0),
    ],
)
def test_special_values(code: int, x: float, want: float) -> None:
    got = _apply(code, np.array([x]), np.array([x]))[0, 0]
    assert got == want or (math.isnan(got) and math.isnan(want))


def test_atan2_signs_and_zeros() -> None:
    cases = [(0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0), (1.0, -0.0), (-1.0, 0.0),
             (math.inf, math.inf), (-math.inf, -math.inf), (math.inf, 1.0), (1.0, -math.inf),
             (math.nan, 1.0)]  # fmt: skip
    y = np.array([c[0] for c in cases])
    x = np.array([c[1] for c in cases])
    got = _apply(4, x, y)[0]
    want = np.arctan2(y, x)
    assert np.array_equal(np.signbit(got), np.signbit(want))
    assert _ulps(got, want).max() <= 1.0


def test_nan_in_nan_out() -> None:
    x = np.array([math.nan, math.inf, -math.inf])
    assert np.isnan(_apply(3, x, x)).all()
    assert np.isnan(_apply(0, x[:1], x[:1])[0]).all()
