# mypy: disable-error-code="call-overload, call-arg, var-annotated, misc, no-untyped-def"
"""The paper planner's horizon loop (``PfMpcPlanner.plan``, eq. 21-29) in one compiled call,
the numpy lines' operations with the kernels' numbers (the same bits on every CPU): the model
step and eq. 28 distance of ``offboard.model.kernel``, the in-horizon weights and N_eff test in
written sum orders, and the resampling of ``offboard.estimation.update_kernel`` drawing from the
planner's own Generator in the same order; within tests/reference_tolerance.py of the numpy
lines.

The cache follows every kernel module's source (``kernel_support.keyed_cache_dir``): editing
``offboard/model/kernel.py`` or ``offboard/estimation/update_kernel.py`` rebuilds this loop too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from offboard.estimation.update_kernel import resample_into
from offboard.model.kernel import (
    _OPTS,
    _RR,
    GENERATOR,
    NOISE_FULL,
    _np_max,
    _np_min,
    distance_into,
    exp_into,
    np_dot,
    np_sum,
    step_into,
)

_F8_1 = types.float64[::1]
_F8_2 = types.float64[:, ::1]
_F8_3 = types.float64[:, :, ::1]


@njit(
    types.int64(
        GENERATOR,
        _F8_2,
        _F8_1,
        _F8_3,
        _F8_3,
        types.int64,
        _F8_1,
        _F8_1,
        types.float64,
        types.float64,
        types.float64,
        types.int64,
        _F8_1,
        _F8_1,
        _F8_1,
        _F8_3,
        _F8_3,
        types.int64[:, ::1],
        types.int64[::1],
        _F8_1,
    ),
    **_OPTS,
)
def paper_plan_into(
    gen,
    xt0: np.ndarray,
    u_prev: np.ndarray,
    du: np.ndarray,
    noise: np.ndarray,
    noise_mode: int,
    K: np.ndarray,
    R: np.ndarray,
    lam: float,
    inv_2s2: float,
    threshold: float,
    scheme: int,
    lo: np.ndarray,
    hi: np.ndarray,
    lw: np.ndarray,
    inputs: np.ndarray,
    states: np.ndarray,
    ancestors: np.ndarray,
    resampled: np.ndarray,
    cost: np.ndarray,
) -> int:
    """From states xt0 (12, M), the last input u_prev (4,), increments du (N_P, 4, M) and xi
    noise (N_P, 6, M) (NOISE_FULL, else unused) with log-weights lw (M,) (updated in place):
    inputs (N_P, 4, M); states (N_P + 1, 12, M), [0] = xt0, [j + 1] the prediction of step j
    before its resampling; per step resampled[j] (0/1) and ancestors[j] (M,) when 1; cost (M,)
    of eq. 29. Returns the number of resamplings."""
    n = du.shape[0]
    m = xt0.shape[1]
    states[0] = xt0
    cur = np.empty((12, m))
    cur[:] = xt0
    u_last = np.empty((4, m))
    for i in range(4):
        for p in range(m):
            u_last[i, p] = u_prev[i]
    d = np.empty(m)
    scratch = np.empty(m)
    w = np.empty(m)
    idx = np.empty(m, dtype=np.int64)
    tmp = np.empty(m)
    distance_into(xt0, R, d, scratch)
    for p in range(m):
        cost[p] = lam * d[p]
    resamples = 0
    for j in range(n):
        u = inputs[j]
        for i in range(4):
            for p in range(m):
                u[i, p] = _np_min(_np_max(u_last[i, p] + du[j, i, p], lo[i]), hi[i])
        nt = noise[j] if noise_mode == NOISE_FULL else noise[0]
        nxt = states[j + 1]
        step_into(cur, u, nt, noise_mode, K, nxt)
        distance_into(nxt, R, d, scratch)
        for p in range(m):
            cost[p] += lam * d[p]
            lw[p] = lw[p] - d[p] * inv_2s2  # eq. 24 with h_p of eq. 28, in log space
        top = lw[0]
        for p in range(1, m):
            v = lw[p]
            if top == top and (v > top or v != v):  # lw.max(): a NaN wins
                top = v
        for p in range(m):
            w[p] = lw[p] - top
        exp_into(w, w)
        total = np_sum(w)
        if total * total < threshold * np_dot(w, w):  # eq. 20: N_eff < N-bar_T
            for p in range(m):
                tmp[p] = w[p] / total
            resample_into(gen, scheme, tmp, idx)
            for p in range(m):
                a = idx[p]
                ancestors[j, p] = a
                for c in range(12):
                    cur[c, p] = nxt[c, a]
                for i in range(4):
                    u_last[i, p] = u[i, a]
                tmp[p] = cost[a]
                lw[p] = 0.0
            for p in range(m):
                cost[p] = tmp[p]
            resampled[j] = 1
            resamples += 1
        else:
            resampled[j] = 0
            cur[:] = nxt
            u_last[:] = u
    wt = 1.0 - lam
    # numpy's einsum sums each column of the (3, M) error in its memory order: after a
    # resampling numpy's states are F-ordered (xt[:, idx]) and stay so (empty_like), and one
    # F-ordered or single column sums as (e0^2 + e2^2) + e1^2.
    one_column = m == 1 or resamples > 0
    for p in range(m):
        e0 = R[_RR] - cur[0, p]
        e1 = R[_RR + 1] - cur[1, p]
        e2 = R[_RR + 2] - cur[2, p]
        if one_column:
            ss = (e0 * e0 + e2 * e2) + e1 * e1
        else:
            ss = (e0 * e0 + e1 * e1) + e2 * e2
        cost[p] += wt * math.sqrt(ss)
    return resamples
