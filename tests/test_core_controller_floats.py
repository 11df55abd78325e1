"""The float helpers that replaced numpy calls on 3-vectors in the controller, the disturbance
observer and the PID baseline give numpy's results bit for bit, special values included."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from offboard import scalar
from offboard.estimation import disturbance

SPECIAL = [0.0, -0.0, 1.0, -1.0, 2.5, -3.75, 1e-300, -1e308, np.inf, -np.inf, np.nan]


def _bits(x: float) -> int:
    return int(np.float64(x).view(np.int64))


def test_clip_is_numpys() -> None:
    clip = scalar.clip
    bounds = [(-1.0, 1.0), (0.12, 1.0), (-0.0, 0.0), (0.0, 0.0), (-2.0, -2.0)]
    for x, (lo, hi) in itertools.product(SPECIAL, bounds):
        ours = clip(x, lo, hi)
        theirs = float(np.clip(np.array([x]), lo, hi)[0])
        assert _bits(ours) == _bits(theirs) or (ours != ours and theirs != theirs), (x, lo, hi)


def test_sign_compares_as_numpys() -> None:
    """scalar.sign is only compared (==) with another sign: equal where np.sign's are."""
    for a, b in itertools.product(SPECIAL, SPECIAL):
        assert (scalar.sign(a) == scalar.sign(b)) == bool(np.sign(a) == np.sign(b)), (a, b)


def test_cross_is_numpys() -> None:
    rng = np.random.default_rng(5)
    cases = [rng.normal(0.0, 10.0, (2, 3)) for _ in range(2000)]
    cases += [np.array([[1e308, -1e308, 3.0], [2.0, 2.0, -0.0]]), np.zeros((2, 3))]
    for a, b in cases:
        ours = np.array(scalar.cross(a.tolist(), b.tolist()))
        with np.errstate(over="ignore"):  # the 1e308 case overflows to inf in both
            theirs = np.cross(a, b)
        assert np.array_equal(ours.view(np.int64), theirs.view(np.int64))


def test_all_finite_is_numpys() -> None:
    values: list[Any] = [
        np.array(v) for v in itertools.product([0.0, 1.0, np.inf, -np.inf, np.nan], repeat=3)
    ]
    values += [np.zeros(0), np.ones((2, 3)), np.array([1, 2, 3]), np.array([1.0, np.nan, 2.0, 3.0])]
    values += [[1.0, 2.0, 3.0], [1.0, float("nan"), 3.0]]
    for v in values:
        assert scalar.all_finite(v) == bool(np.all(np.isfinite(v))), v


def test_disturbance_update_is_the_numpy_formula() -> None:
    """d <- clip(d + (v_post - v_prior) / tau, +-max), as numpy computed it before."""
    rng = np.random.default_rng(9)
    obs = disturbance.DisturbanceObserver(0.7, 0.5)
    ref = np.zeros(3)
    for k in range(3000):
        prior, post = rng.normal(0.0, 0.3, (2, 3))
        if k % 97 == 0:
            post[1] = np.nan  # a non-finite step changes nothing
        obs.update(prior, post)
        step = (post - prior) / 0.7
        if np.all(np.isfinite(step)):
            np.clip(ref + step, -0.5, 0.5, out=ref)
        assert np.array_equal(obs.accel_ned_m_s2.view(np.int64), ref.view(np.int64)), k
    assert np.abs(ref).max() == 0.5  # the limit was reached
