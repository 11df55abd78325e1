"""How closely the numpy reference agrees with the compiled kernels (issue 23, item 3).

The kernels define the numbers (the same bits on every CPU); the numpy reference is the
readable statement of the same math, run with numpy's and libm's exp, log, sin, cos and
OpenBLAS's sum orders, which differ per CPU. The two agree within rounding:

- ``STEP_TOL``: one call (a model step, a distance, a weighing): each output within 16 ulp of
  max(|value|, 1); measured: 2 ulp (M = 1000 random states, dt 0.01 and 0.05 s).
- ``CHAIN_TOL``: a chain of calls whose rounding differences feed each other (a 40-step
  rollout and its cost, a plan, the filter over a dozen steps): relative 1e-9 of
  max(|value|, 1).

Over a whole closed-loop flight there is no such bound: the planners' sampling and the filter's
resampling are chaotic, so one ulp early on changes later draws' outcomes; there the two
backends fly two realizations of the same controller, and the agreement is stated as flight
figures (tests/test_core_kernel.py).
"""

from __future__ import annotations

import numpy as np

EPS = float(np.finfo(float).eps)
STEP_TOL = 16 * EPS
CHAIN_TOL = 1e-9


def assert_close(a: object, b: object, tol: float = STEP_TOL, what: str = "") -> None:
    """a and b (arrays or scalars) of one shape, NaN and infinities in the same places, every
    finite pair within tol * max(|a|, |b|, 1)."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert x.shape == y.shape, f"{what}: shapes {x.shape} != {y.shape}"
    assert np.array_equal(np.isnan(x), np.isnan(y)), f"{what}: NaN in different places"
    fin = np.isfinite(x) & np.isfinite(y)
    assert np.array_equal(x[~fin & ~np.isnan(x)], y[~fin & ~np.isnan(y)]), f"{what}: infinities"
    scale = np.maximum(np.maximum(np.abs(x[fin]), np.abs(y[fin])), 1.0)
    err = np.abs(x[fin] - y[fin]) / scale
    worst = float(err.max()) if err.size else 0.0
    assert worst <= tol, f"{what}: relative difference {worst:.3g} > {tol:.3g}"
