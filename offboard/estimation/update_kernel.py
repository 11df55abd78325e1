# mypy: disable-error-code="call-overload, call-arg, var-annotated, misc, no-untyped-def"
"""The particle filter's update (eq. 18-20), its estimates, its regularized resampling and the
resampling schemes, compiled (numba): the numba backend's numbers, the same on every CPU.

Same rules as ``offboard.model.kernel`` (explicit signatures on C-contiguous float64 arrays,
compiled or loaded from numba's cache at import, fastmath off, exp/log/sin/cos/atan2 from
``offboard.model.fma_kernel``, every sum in a written order, no BLAS, no LAPACK: the
covariance's square root is this module's Jacobi iteration). ``ParticleFilter`` on numpy is the
readable reference, equal within tests/reference_tolerance.py's tolerances. Uniform draws are the
filter's own numpy Generator's (exact); the multinomial scheme turns M + 1 of them into
exponentials by inversion (-log1p(-u)), as the reference does with numpy's log1p; normals
come from ``offboard.model.pcg64_kernel``, drawn by the caller.

The cache follows every kernel module's source (``kernel_support.keyed_cache_dir``): editing
``offboard/model/kernel.py`` rebuilds these functions too.

``predict_weigh_drawn_into`` is the whole filter step of ``ParticleFilter.advance`` in one call
(the predict's model steps and process noise, the weighing, the normalized weights the
estimates use); ``resample_shrink_drawn_into`` the resampling's gather and shrink,
``liu_west_into`` and ``jitter_into`` its regularization.

Observation vector ``obs`` (12,): position NED m, Euler angles rad, body rates rad/s, reported
velocity NED m/s; ``inv_var`` (12,): 1 / the matching variances; ``has`` (3,) int64: whether the
angles, the rates, the velocity are weighed.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from offboard.model import fma_kernel as _fk
from offboard.model import kernel
from offboard.model.fma_kernel import fma as _fma
from offboard.model.kernel import (
    _OPTS,
    GEMV_CHAIN,
    GEMV_N,
    GEMV_T,
    GENERATOR,
    _np_max,
    _wsum,
    dot3,
)

SYSTEMATIC, STRATIFIED, MULTINOMIAL = 0, 1, 2
SCHEME_CODES = {"systematic": SYSTEMATIC, "stratified": STRATIFIED, "multinomial": MULTINOMIAL}

_TWO_PI = 2.0 * np.pi


@njit(inline="always", **{k: v for k, v in _OPTS.items() if k != "cache"})
def _wrap(a: float) -> float:
    """rotations.wrap_angle of one angle: (a + pi) % (2 pi) - pi, numpy's float remainder."""
    x = a + np.pi
    mod = np.fmod(x, _TWO_PI)
    if mod != 0.0:
        if mod < 0.0:  # the divisor is positive: a negative fmod moves up by it
            mod += _TWO_PI
    else:
        mod = 0.0  # copysign(0, divisor)
    return mod - np.pi


@njit(
    types.float64(
        types.float64[:, ::1],
        types.boolean,
        types.float64[::1],
        types.float64[::1],
        types.float64[::1],
        types.int64[::1],
        types.float64,
        types.float64[::1],
        types.float64[::1],
    ),
    **_OPTS,
)
def weigh_into(
    xt: np.ndarray,
    f_order: bool,
    logw: np.ndarray,
    obs: np.ndarray,
    inv_var: np.ndarray,
    has: np.ndarray,
    reinit_chi2: float,
    new_logw: np.ndarray,
    w: np.ndarray,
) -> float:
    """Eq. 18-20 for particles xt (12, M) (component-major: particles.T) with log-weights
    logw (M,): new_logw (M,) and the normalized weights w (M,); returns N_eff, or -1.0 when the
    cloud has lost the vehicle (no finite position chi^2, the closest beyond reinit_chi2, or no
    finite log-weight), in which case the outputs are meaningless and the caller re-initializes.
    f_order: whether the filter's particles (M, 12) are F-ordered, which orders numpy's sums."""
    m = xt.shape[1]
    m4 = m & -4
    any_finite = False
    lo = np.inf
    for j in range(m):
        if m == 1 or (f_order and j >= m4):
            mode = GEMV_CHAIN
        else:
            mode = GEMV_N if f_order else GEMV_T
        r0 = xt[0, j] - obs[0]
        r1 = xt[1, j] - obs[1]
        r2 = xt[2, j] - obs[2]
        chi2 = dot3(r0 * r0, r1 * r1, r2 * r2, inv_var, 0, mode)
        if math.isfinite(chi2):
            any_finite = True
        if chi2 < lo:  # np.nanmin: NaNs left out
            lo = chi2
        ll = -0.5 * chi2
        if has[0]:
            a0 = _wrap(xt[6, j] - obs[3])
            a1 = _wrap(xt[7, j] - obs[4])
            a2 = _wrap(xt[8, j] - obs[5])
            ll -= dot3(0.5 * (a0 * a0), 0.5 * (a1 * a1), 0.5 * (a2 * a2), inv_var, 3, mode)
        if has[1]:
            b0 = xt[9, j] - obs[6]
            b1 = xt[10, j] - obs[7]
            b2 = xt[11, j] - obs[8]
            ll -= dot3(0.5 * (b0 * b0), 0.5 * (b1 * b1), 0.5 * (b2 * b2), inv_var, 6, mode)
        if has[2]:
            c0 = xt[3, j] - obs[9]
            c1 = xt[4, j] - obs[10]
            c2 = xt[5, j] - obs[11]
            ll -= dot3(0.5 * (c0 * c0), 0.5 * (c1 * c1), 0.5 * (c2 * c2), inv_var, 9, mode)
        new_logw[j] = logw[j] + ll
    if not any_finite or lo > reinit_chi2:
        return -1.0
    top = -np.inf
    finite = False
    for j in range(m):
        v = new_logw[j]
        if not math.isfinite(v):
            new_logw[j] = -np.inf
        else:
            finite = True
            if v > top:
                top = v
    if not finite:
        return -1.0
    for j in range(m):
        w[j] = new_logw[j] - top
    kernel.exp_into(w, w)
    total = kernel.np_sum(w)
    for j in range(m):
        w[j] = w[j] / total
    for j in range(m):
        new_logw[j] = _np_max(w[j], 1e-300)
    kernel.log_into(new_logw, new_logw)
    return 1.0 / kernel.np_dot(w, w)


@njit(**{k: v for k, v in _OPTS.items() if k != "cache"})
def _less(a: float, b: float) -> bool:
    """numpy's sort order for float64: NaN last."""
    return a < b or (b != b and a == a)


@njit(**{k: v for k, v in _OPTS.items() if k != "cache"})
def _searchsorted_right(cdf: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    """np.searchsorted(cdf, u, side="right") into out, numpy's binary search step for step
    (its bounds carried over from the previous key), so even an unsorted cdf gives numpy's."""
    n = cdf.size
    lo = 0
    hi = n
    last = u[0] if u.size else 0.0
    for i in range(u.size):
        key = u[i]
        if not _less(key, last):  # last <= key: keep the lower bound
            hi = n
        else:
            lo = 0
            hi = hi + 1 if hi < n else n
        last = key
        while lo < hi:
            mid = lo + ((hi - lo) >> 1)
            if _less(key, cdf[mid]):
                hi = mid
            else:
                lo = mid + 1
        out[i] = lo


@njit(inline="always", **{k: v for k, v in _OPTS.items() if k != "cache"})
def _scheme_draws(gen, scheme: int, m: int) -> np.ndarray:
    """The uniforms the scheme takes for M particles: one (systematic), M (stratified),
    M + 1 (multinomial, turned into exponentials by ``_ancestors_from``)."""
    n = 1 if scheme == SYSTEMATIC else m if scheme == STRATIFIED else m + 1
    d = np.empty(n)
    for i in range(n):
        d[i] = gen.random()
    return d


@njit(inline="always", **{k: v for k, v in _OPTS.items() if k != "cache"})
def _ancestors_from(scheme: int, w: np.ndarray, draws: np.ndarray, out: np.ndarray) -> None:
    """Ancestor indices (M,) of normalized weights w (M,) by resampling.SCHEMES[scheme] from
    its draws (``_scheme_draws``), the numpy scheme's operations in its order."""
    m = w.shape[0]
    u = np.empty(m)
    if scheme == SYSTEMATIC:
        r = draws[0]
        for i in range(m):
            u[i] = (r + float(i)) / m
    elif scheme == STRATIFIED:
        for i in range(m):
            u[i] = (draws[i] + float(i)) / m
    else:  # exponential spacings, each -log(1 - uniform) (inversion: no libm, no ziggurat)
        e = np.empty(draws.shape[0])
        for i in range(draws.shape[0]):
            e[i] = -_fk.log1p(-draws[i])
        total = kernel.np_sum(e)
        acc = 0.0
        for i in range(m):
            acc = e[i] if i == 0 else acc + e[i]
            u[i] = acc / total
    cdf = np.empty(m)
    acc = 0.0
    for i in range(m):
        acc = w[i] if i == 0 else acc + w[i]
        cdf[i] = acc
    cdf[m - 1] = 1.0
    _searchsorted_right(cdf, u, out)


@njit(types.void(GENERATOR, types.int64, types.float64[::1], types.int64[::1]), **_OPTS)
def resample_into(gen, scheme: int, w: np.ndarray, out: np.ndarray) -> None:
    """Ancestor indices (M,) of normalized weights w (M,) by resampling.SCHEMES[scheme], with
    the same uniform draws from gen as the numpy scheme makes (``resampling.scheme_draws``)."""
    _ancestors_from(scheme, w, _scheme_draws(gen, scheme, w.shape[0]), out)


@njit(inline="always", **{k: v for k, v in _OPTS.items() if k != "cache"})
def _normalized_into(logw: np.ndarray, w: np.ndarray) -> None:
    """resampling.normalized_weights(logw) into w (M,): exp(logw - np.max(logw)) / its sum
    (np.max propagates NaN; numpy's SVML exp and pairwise sum)."""
    m = logw.shape[0]
    top = logw[0]
    for j in range(1, m):
        v = logw[j]
        if v > top or v != v:
            top = v
            if v != v:
                break
    for j in range(m):
        w[j] = logw[j] - top
    kernel.exp_into(w, w)
    total = kernel.np_sum(w)
    for j in range(m):
        w[j] = w[j] / total


FLAG_NOISY, FLAG_PUSHED, FLAG_PRIOR, FLAG_F_ORDER = 3, 4, 5, 6
"""Indices in the flags vector (7,) int64 of ``predict_weigh_drawn_into``, after ``has``'s three."""

_PREDICT_WEIGH_ARGS = (
    types.float64[:, ::1],  # xt
    types.float64[:, ::1],  # step_consts
    types.float64[:, ::1],  # step_inputs
    types.float64[::1],  # process_std
    types.float64[::1],  # accel
    types.float64[::1],  # logw
    types.float64[::1],  # obs
    types.float64[::1],  # inv_var
    types.int64[::1],  # flags
    types.float64,  # reinit_chi2
    types.float64[:, ::1],  # out
    types.float64[::1],  # new_logw
    types.float64[::1],  # w
    types.float64[::1],  # w_prior
    types.float64[::1],  # w_post
)
"""15 arguments (16 with the draws): not 20, whose argument tuples CPython keeps on its free
list of 20-tuples (2000 of them, 400 kB that tracemalloc counts as growth in a flight's first
2000 steps)."""


@njit(**{k: v for k, v in _OPTS.items() if k != "cache"})
def _predict_weigh(
    z, xt, step_consts, step_inputs, process_std, accel, logw, obs, inv_var, flags, reinit_chi2,
    out, new_logw, w, w_prior, w_post,
):  # fmt: skip
    """``predict_weigh_drawn_into``'s body."""
    n_steps = step_consts.shape[0]
    m = xt.shape[1]
    noisy = flags[FLAG_NOISY] != 0
    pushed = flags[FLAG_PUSHED] != 0
    if n_steps == 0:
        out[:, :] = xt
    else:
        ut = np.empty((4, m))
        nt = np.empty((6, m))  # unread when mode is NOISE_NONE
        mode = kernel.NOISE_FULL if (noisy or pushed) else kernel.NOISE_NONE
        cur = xt
        for s in range(n_steps):
            for i in range(4):
                ui = step_inputs[s, i]
                for j in range(m):
                    ut[i, j] = ui
            if noisy:
                zs = z[s]
                for j in range(m):
                    for c in range(6):
                        nt[c, j] = zs[j, c] * process_std[c]
                if pushed:
                    for c in range(3):
                        a = accel[c]
                        for j in range(m):
                            nt[c, j] += a
            elif pushed:
                for c in range(6):
                    a = accel[c] if c < 3 else 0.0
                    for j in range(m):
                        nt[c, j] = 0.0 + a
            nxt = out if s == n_steps - 1 else np.empty((12, m))
            kernel.step_into(cur, ut, nt, mode, step_consts[s], nxt)
            cur = nxt
    if flags[FLAG_PRIOR] != 0:
        _normalized_into(logw, w_prior)
    f_order = flags[FLAG_F_ORDER] != 0
    n_eff = weigh_into(out, f_order, logw, obs, inv_var, flags, reinit_chi2, new_logw, w)
    if n_eff >= 0.0:
        _normalized_into(new_logw, w_post)
    return n_eff


@njit(types.float64(types.float64[:, :, ::1], *_PREDICT_WEIGH_ARGS), **_OPTS)
def predict_weigh_drawn_into(
    z: np.ndarray,
    xt: np.ndarray,
    step_consts: np.ndarray,
    step_inputs: np.ndarray,
    process_std: np.ndarray,
    accel: np.ndarray,
    logw: np.ndarray,
    obs: np.ndarray,
    inv_var: np.ndarray,
    flags: np.ndarray,
    reinit_chi2: float,
    out: np.ndarray,
    new_logw: np.ndarray,
    w: np.ndarray,
    w_prior: np.ndarray,
    w_post: np.ndarray,
) -> float:
    """One filter step in one call: ``ParticleFilter.predict`` over each model step then
    ``ParticleFilter.update`` without its resampling, on the numba backend.

    z (S, M, 6): the process noise's N(0, 1) draws, made by the caller (``pcg64_kernel``; no
    Generator to unbox, which costs numba about 9 us a call). xt (12, M): the particles
    (particles.T, C-contiguous). Model step s of S: constants step_consts[s] (S, N_CONSTS)
    (``Stepper.kernel_consts`` of its size), input step_inputs[s] (S, 4). flags (7,) int64:
    ``has`` (whether the angles, the rates, the velocity are weighed), then FLAG_NOISY,
    FLAG_PUSHED, FLAG_PRIOR, FLAG_F_ORDER. Per step, when noisy, z[s] * process_std (6,), plus
    accel (3,) m/s^2 NED when pushed (the disturbance estimate). out (12, M) receives the
    predicted particles (xt copied when S = 0). Then ``weigh_into`` on them (F_ORDER: whether
    the filter's particles (M, 12) are F-ordered, as predict leaves them) into new_logw,
    w (M,). w_prior (M,): the normalized weights of logw (what ``estimate`` weighs before the
    update) when PRIOR; w_post (M,): those of new_logw. Returns N_eff, or -1.0 when the cloud
    has lost the vehicle (w, w_post meaningless; the caller re-initializes)."""
    return _predict_weigh(z, xt, step_consts, step_inputs, process_std, accel, logw, obs,
                          inv_var, flags, reinit_chi2, out, new_logw, w, w_prior,
                          w_post)  # fmt: skip


_SHRINK_ARGS = (
    types.float64[::1],  # w
    types.float64[:, ::1],  # xt
    types.float64[::1],  # mean
    types.float64,  # a
    types.boolean,  # regularized
    types.float64[:, ::1],  # out
)


@njit(inline="always", **{k: v for k, v in _OPTS.items() if k != "cache"})
def _gather_shrink(idx, xt, mean, a, regularized, out):
    """out (M, 12) = particles xt (12, M) of the ancestors idx (M,), shrunk towards mean (12,)
    by a (``a * x + (1 - a) * mean``) when regularized."""
    b = 1.0 - a
    for i in range(idx.shape[0]):
        k = idx[i]
        if regularized:
            for c in range(12):
                out[i, c] = a * xt[c, k] + b * mean[c]
        else:
            for c in range(12):
                out[i, c] = xt[c, k]


@njit(types.void(types.int64, types.float64[::1], *_SHRINK_ARGS), **_OPTS)
def resample_shrink_drawn_into(
    scheme: int,
    draws: np.ndarray,
    w: np.ndarray,
    xt: np.ndarray,
    mean: np.ndarray,
    a: float,
    regularized: bool,
    out: np.ndarray,
) -> None:
    """The resampling's ancestors from the scheme's draws (``rng.random()``, ``rng.random(M)``
    or ``rng.random(M + 1)``: ``resampling.scheme_draws``), the gather and the Liu-West shrink
    toward mean, made by the caller: no Generator to unbox (see ``predict_weigh_drawn_into``)."""
    idx = np.empty(w.shape[0], dtype=np.int64)
    _ancestors_from(scheme, w, draws, idx)
    _gather_shrink(idx, xt, mean, a, regularized, out)


_INL = {k: v for k, v in _OPTS.items() if k != "cache"}


@njit("void(float64[::1], float64[:, ::1], float64[::1])", **_OPTS)
def mean_state_into(w: np.ndarray, xt: np.ndarray, out: np.ndarray) -> None:
    """out (12,) = the mean state of particles xt (12, M) under normalized weights w (M,), the
    angles (rows 6-8) on the circle: atan2(sum w sin, sum w cos) (``particle_filter.
    _mean_state`` on numpy)."""
    m = xt.shape[1]
    s = np.empty(m)
    c = np.empty(m)
    for r in range(12):
        if 6 <= r < 9:
            for j in range(m):
                s[j], c[j] = _fk.sincos(xt[r, j])
            out[r] = _fk.atan2(_wsum(w, s), _wsum(w, c))
        else:
            out[r] = _wsum(w, xt[r])


@njit("void(float64[::1], float64[::1])", **_OPTS)
def normalized_weights_into(logw: np.ndarray, w: np.ndarray) -> None:
    """w (M,) = resampling.normalized_weights(logw): exp(logw - max) / its sum."""
    _normalized_into(logw, w)


_JACOBI_SWEEPS = 60


@njit(inline="always", **_INL)
def _jacobi_eigen(a: np.ndarray, v: np.ndarray) -> None:
    """Cyclic Jacobi on the symmetric a (n, n), in place: a ends diagonal (the eigenvalues),
    v (n, n) holds the eigenvectors as columns. Rotations in the order p < q, row by row,
    until the off-diagonal mass is below 1e-30 of the diagonal's (or _JACOBI_SWEEPS)."""
    n = a.shape[0]
    for i in range(n):
        for k in range(n):
            v[i, k] = 1.0 if i == k else 0.0
    for _ in range(_JACOBI_SWEEPS):
        off = 0.0
        diag = 0.0
        for p in range(n):
            diag += a[p, p] * a[p, p]
            for q in range(p + 1, n):
                off += a[p, q] * a[p, q]
        if not off > 1e-30 * diag:  # also when off is NaN
            return
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):
                    akp = a[k, p]
                    akq = a[k, q]
                    a[k, p] = c * akp - s * akq
                    a[k, q] = s * akp + c * akq
                for k in range(n):
                    apk = a[p, k]
                    aqk = a[q, k]
                    a[p, k] = c * apk - s * aqk
                    a[q, k] = s * apk + c * aqk
                for k in range(n):
                    vkp = v[k, p]
                    vkq = v[k, q]
                    v[k, p] = c * vkp - s * vkq
                    v[k, q] = s * vkp + c * vkq


@njit("boolean(float64[::1], float64[:, ::1], float64[::1], float64[:, ::1])", **_OPTS)
def liu_west_into(w: np.ndarray, xt: np.ndarray, mean: np.ndarray, root: np.ndarray) -> bool:
    """The moments of ``ParticleFilter._resample_regularized`` for particles xt (12, M) under
    normalized weights w (M,): mean (12,) = w @ x (angles too, linearly, as numpy), and root
    (12, 12) the symmetric square root V sqrt(max(L, 0)) V^T of the weighted covariance
    (d * w).T @ d, d = x - mean (Jacobi's eigenvectors V, eigenvalues L). False, root zeroed,
    when the covariance is not finite."""
    m = xt.shape[1]
    for r in range(12):
        mean[r] = _wsum(w, xt[r])
    d = np.empty((12, m))
    e = np.empty((12, m))
    for r in range(12):
        mr = mean[r]
        for j in range(m):
            d[r, j] = xt[r, j] - mr
            e[r, j] = d[r, j] * w[j]
    cov = np.empty((12, 12))
    finite = True
    for a in range(12):
        for b in range(a, 12):
            acc = _wsum(e[a], d[b])
            cov[a, b] = acc
            cov[b, a] = acc
            finite = finite and math.isfinite(acc)
    if not finite:
        root[:, :] = 0.0
        return False
    vecs = np.empty((12, 12))
    _jacobi_eigen(cov, vecs)
    sq = np.empty(12)
    for k in range(12):
        sq[k] = math.sqrt(_np_max(cov[k, k], 0.0))
    for a in range(12):
        for b in range(12):
            acc = 0.0
            for k in range(12):
                acc = _fma(vecs[a, k] * sq[k], vecs[b, k], acc)
            root[a, b] = acc
    return True


@njit("void(float64[:, ::1], float64[:, ::1], float64[:, ::1], float64)", **_OPTS)
def jitter_into(out: np.ndarray, z: np.ndarray, root: np.ndarray, scale: float) -> None:
    """out (M, 12) += scale * (z @ root.T) for z (M, 12), root (12, 12): each product a
    written fma chain over k ascending."""
    m = out.shape[0]
    for i in range(m):
        for c in range(12):
            acc = 0.0
            for k in range(12):
                acc = _fma(z[i, k], root[c, k], acc)
            out[i, c] = out[i, c] + scale * acc
