# mypy: disable-error-code="call-overload, call-arg, var-annotated, misc, no-untyped-def"
"""The compiled particle step (numba): the model step of ``offboard.model.dynamics``, the
distance of eq. 28 and the improved planner's rollout. This kernel defines the numbers of a
flight on the numba backend, the same bits on every CPU numba compiles for.

Import cost and compile time are paid once, when a PF-MPC policy is built (before any arming):
every function has an explicit signature on C-contiguous float64 arrays, so it is compiled
(or loaded from numba's cache, ``cache=True``) when this module is imported and can never be
compiled again mid-flight; an array of another layout is a TypeError, never a compile. The
callers make every array C-contiguous (``np.ascontiguousarray``) first.

Why the bits do not depend on the CPU (tests/test_kernel_hashes.py hashes its outputs under every
target and compares them with the committed ones):
- exp, log, sin, cos and atan2 are ``offboard.model.fma_kernel``'s, written from IEEE
  operations and fused multiply-adds: no libm, no SVML, no fastmath (no contraction either:
  every fma is written).
- every sum and small product has one written order here (``np_dot``, ``dot3``, ``_dot4``,
  ``np_sum``): no BLAS.
- np.maximum / np.minimum keep NaN and return the second operand on ties, as here.
- vectorized loops compute, lane by lane, the scalar loop's operations: the vector width
  changes no bit.
The numpy code of ``offboard.model.dynamics`` is the readable reference: the same equations,
with numpy's exp/sin/cos and BLAS, equal to this kernel within the tolerance that
tests/reference_tolerance.py states, not bit for bit.

Randomness: normal draws come from ``offboard.model.pcg64_kernel`` (numpy's PCG64 and its
ziggurat, inline, with this package's exp and log1p in the ziggurat's rare paths), on the
caller's own numpy Generator state; uniform draws (resampling) are numpy's, which are exact.

Constants are packed in one float64 vector (``pack_consts``); component-major arrays: states
(12, M), inputs (4, M), noise (6, M) or one column (6, 1) broadcast to all particles.

Speed: the step and the eq. 28 distance run on tiles of ``_TW`` particles copied into one
local array (``_tile_kernels``), where LLVM can prove the loads and stores disjoint and
vectorizes the arithmetic; each lane does the scalar operations in the scalar order.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from offboard.model import fma_kernel as _fk
from offboard.model.fma_kernel import fma as _fma
from offboard.model.kernel_support import offboard_cache_dir
from offboard.model.rotations import PITCH_LIMIT_RAD

# Before the first @njit: every kernel module's cache is keyed on all their sources.
numba.config.CACHE_DIR = offboard_cache_dir(numba.config.CACHE_DIR)  # type: ignore[attr-defined]

GENERATOR = numba.typeof(np.random.default_rng(0))
"""numba's type of a numpy Generator (any bit generator), for the explicit signatures."""

NOISE_NONE = 0
NOISE_FULL = 1  # noise (6, M): one column per particle
NOISE_COLUMN = 2  # noise (6, 1): the same push for every particle

# Layout of the constants vector.
_FMAX, _NEG_INV_M, _G = 0, 1, 2
_DRAG, _INV_J, _GYRO = 3, 6, 9
_S2MAX = 12
_LMD, _OML, _IGJ, _GAIN, _DECAY = 13, 16, 17, 20, 23
_DT, _HALF_DT2, _HALF_DT, _PL = 26, 27, 28, 29
_AINV, _A = 30, 46
_TRIG = 62  # TRIG_LIBM or TRIG_POLY: which sin/cos the step uses
N_CONSTS = 63

TRIG_LIBM = 0.0  # the numpy reference's np.sin, np.cos (the kernel: fma_kernel.sincos)
TRIG_POLY = 1.0  # the numpy reference's rotations.sincos (the kernel: fma_kernel.sincos)

# Layout of the reference vector (eq. 27 frozen at one measurement).
_RY, _RR, _RNEG_INV_TS, _RHAS_DIR, _RFRAME, _RYDIFF = 0, 3, 6, 7, 8, 12
N_REF = 13


_OPTS = {"fastmath": False, "cache": True, "nogil": True, "error_model": "numpy"}
_INLINE_OPTS = {k: v for k, v in _OPTS.items() if k != "cache"}


@njit("void(float64[::1], float64[::1])", **_OPTS)
def exp_into(x: np.ndarray, out: np.ndarray) -> None:
    """out = exp(x) (fma_kernel.exp) for x, out (n,) (x and out may be the same array)."""
    for i in range(x.size):
        out[i] = _fk.exp(x[i])


@njit("void(float64[::1], float64[::1])", **_OPTS)
def log_into(x: np.ndarray, out: np.ndarray) -> None:
    """out = log(x) (fma_kernel.log) for x, out (n,) (x and out may be the same array)."""
    for i in range(x.size):
        out[i] = _fk.log(x[i])


@njit(inline="always", **_INLINE_OPTS)
def _pairwise_leaf(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's DOUBLE_pairwise_sum of a[lo:lo + n] for n <= 128: 8 lanes, then the rest."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    end = n - (n % 8)
    while i < end:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit("float64(float64[::1])", **_OPTS)
def np_sum(a: np.ndarray) -> float:
    """a.sum() of a contiguous (n,), bit for bit: numpy's pairwise sum (halves rounded down to
    a multiple of 8 above 128 elements), added onto 0. The recursion runs on explicit stacks."""
    seg_lo = np.empty(64, dtype=np.int64)
    seg_n = np.empty(64, dtype=np.int64)
    stage = np.empty(64, dtype=np.int64)
    vals = np.empty(64)
    top = 0
    nv = 0
    seg_lo[0], seg_n[0], stage[0] = 0, a.size, 0
    while top >= 0:
        lo, n = seg_lo[top], seg_n[top]
        if n <= 128:
            vals[nv] = _pairwise_leaf(a, lo, n)
            nv += 1
            top -= 1
            continue
        n2 = n // 2
        n2 -= n2 % 8
        if stage[top] == 0:
            stage[top] = 1
            top += 1
            seg_lo[top], seg_n[top], stage[top] = lo, n2, 0
        elif stage[top] == 1:
            stage[top] = 2
            top += 1
            seg_lo[top], seg_n[top], stage[top] = lo + n2, n - n2, 0
        else:
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            top -= 1
    return 0.0 + vals[0]


@njit("float64(float64[::1], float64[::1])", **_OPTS)
def np_dot(x: np.ndarray, y: np.ndarray) -> float:
    """np.dot(x, y) of two contiguous (n,) as one-thread OpenBLAS SkylakeX ddot computes it:
    ddot.c's n & -16 leading terms in ddot_microk_skylakex-2.c (four 8-lane FMA accumulators
    over blocks of 32, folded to four 4-lane ones, those over blocks of 16, added in order,
    halves, then hadd), the rest a running FMA; numpy adds the result onto 0. (OpenBLAS splits
    n > 10000 over threads when it has more than one; controllers pin it to one.)"""
    n = x.size
    n1 = n & -16
    dot = 0.0
    i = 0
    if n1:
        wide = np.zeros(32)
        n32 = n1 & -32
        while i < n32:
            for lane in range(32):
                wide[lane] = _fma(x[i + lane], y[i + lane], wide[lane])
            i += 32
        acc = np.empty(16)
        for q in range(4):
            for lane in range(4):
                acc[4 * q + lane] = wide[8 * q + lane] + wide[8 * q + 4 + lane]
        while i < n1:
            for lane in range(16):
                acc[lane] = _fma(x[i + lane], y[i + lane], acc[lane])
            i += 16
        v0 = ((acc[0] + acc[4]) + acc[8]) + acc[12]
        v1 = ((acc[1] + acc[5]) + acc[9]) + acc[13]
        v2 = ((acc[2] + acc[6]) + acc[10]) + acc[14]
        v3 = ((acc[3] + acc[7]) + acc[11]) + acc[15]
        dot = (v0 + v2) + (v1 + v3)
    while i < n:
        dot = _fma(y[i], x[i], dot)
        i += 1
    return 0.0 + dot


@njit(inline="always", **_INLINE_OPTS)
def _wsum(w: np.ndarray, row: np.ndarray) -> float:
    """sum_j w[j] row[j] for w, row (M,) in one written order: four fma chains over j mod 4
    (the last M mod 4 terms on the first), then (0 + 1) + (2 + 3)."""
    m = w.shape[0]
    m4 = m & -4
    a0 = a1 = a2 = a3 = 0.0
    for j in range(0, m4, 4):
        a0 = _fma(w[j], row[j], a0)
        a1 = _fma(w[j + 1], row[j + 1], a1)
        a2 = _fma(w[j + 2], row[j + 2], a2)
        a3 = _fma(w[j + 3], row[j + 3], a3)
    for j in range(m4, m):
        a0 = _fma(w[j], row[j], a0)
    return (a0 + a1) + (a2 + a3)


@njit("void(float64[::1], float64[:, :, ::1], float64[:, ::1])", **_OPTS)
def mppi_sequence_into(logq: np.ndarray, inputs: np.ndarray, out: np.ndarray) -> None:
    """out (N_P, 4) = inputs (N_P, 4, M) @ q with q = exp(logq - max logq) / its sum, for logq
    (M,): the improved planner's importance-weighted average (max propagates NaN)."""
    m = logq.shape[0]
    top = logq[0]
    for j in range(1, m):
        v = logq[j]
        if top == top and (v > top or v != v):
            top = v
    q = np.empty(m)
    for j in range(m):
        q[j] = _fk.exp(logq[j] - top)
    total = np_sum(q)
    for j in range(m):
        q[j] = q[j] / total
    for k in range(inputs.shape[0]):
        for i in range(inputs.shape[1]):
            out[k, i] = _wsum(q, inputs[k, i])


GEMV_T, GEMV_N, GEMV_CHAIN = 0, 1, 2
"""How numpy's (M, 3) @ (3,) sums one row, by the matrix's layout: C order is OpenBLAS's
dgemv_t tail; F order is dgemv_n, whose 4-row blocks differ from its last M % 4 rows; M = 1
(and those last rows) a plain FMA chain from 0."""


@njit(inline="always", **_INLINE_OPTS)
def dot3(a0: float, a1: float, a2: float, x: np.ndarray, o: int, mode: int) -> float:
    """One row [a0, a1, a2] of numpy's (M, 3) @ x[o:o + 3], summed as ``mode`` (GEMV_*) says:
    GCC-contracted FMAs added onto numpy's zeroed output."""
    if mode == GEMV_T:
        return 0.0 + _fma(a2, x[o + 2], _fma(a0, x[o], a1 * x[o + 1]))
    if mode == GEMV_N:
        return (0.0 + _fma(a0, x[o], a1 * x[o + 1])) + a2 * x[o + 2]
    return 0.0 + _fma(a2, x[o + 2], _fma(a1, x[o + 1], _fma(a0, x[o], 0.0)))


@njit(inline="always", **_INLINE_OPTS)
def _np_max(a: float, b: float) -> float:
    """np.maximum(a, b): NaN propagates, ties return b."""
    return a if (a > b or a != a) else b


@njit(inline="always", **_INLINE_OPTS)
def _np_min(a: float, b: float) -> float:
    """np.minimum(a, b): NaN propagates, ties return b."""
    return a if (a < b or a != a) else b


# The step on tiles. With the rows of the caller's arrays the particle loop has some 31 row
# pointers whose distances are known only at run time: LLVM would need a runtime overlap check
# per pair ("too many memory checks") and keeps the loop scalar. Here each pass copies W
# particles into one local array, every row at a constant offset of W lanes from the same base,
# computes there (LLVM proves the loads and stores disjoint and vectorizes the arithmetic), and
# copies the next state out. Each lane computes exactly the operations of the scalar loop, so
# the results do not depend on W or on the vector width.
_TW = 32  # particles per tile
_TX = 0  # 12 rows: the state
_TU = 12  # 4 rows: the input
_TN = 16  # 6 rows: the noise (a full column per particle, or one column copied to all lanes)
_TS = 22  # 3 rows: sin of the attitude
_TC = 25  # 3 rows: its cos
_TO = 28  # 12 rows: the next state
_TD = 40  # 2 rows: the eq. 28 distance of the positions in rows _TO.._TO + 2, its exp argument
_T_ROWS = 42


@intrinsic
def _prefer_512(typingctx):
    """Mark the function being compiled "prefer-vector-width"="512": LLVM then vectorizes its
    loops with 8 float64 lanes (zmm) instead of the 4 (ymm) it prefers on this CPU model. The
    lanes compute the same IEEE operations either way. (llvmlite's attribute set only takes
    names it knows, so the string attribute is added to the underlying set.)"""

    def codegen(context, builder, signature, args):
        set.add(builder.function.attributes, '"prefer-vector-width"="512"')
        return context.get_dummy_value()

    return types.void(), codegen


@njit(inline="always", **_INLINE_OPTS)
def _row4(K: np.ndarray, o: int) -> tuple[float, float, float, float]:
    return K[o], K[o + 1], K[o + 2], K[o + 3]


@njit(inline="always", **_INLINE_OPTS)
def _dot4(k: tuple, b0: float, b1: float, b2: float, b3: float, m1: bool) -> float:
    """A row k (4 floats) of a (4, 4) matrix times a column: OpenBLAS's gemm order, gemv's when
    M = 1."""
    k0, k1, k2, k3 = k
    if m1:
        return (k0 * b0 + k2 * b2) + (k1 * b1 + k3 * b3)
    return _fma(k3, b3, _fma(k2, b2, _fma(k1, b1, k0 * b0)))


def _tile_kernels(W: int, m1: bool):
    """The tile functions for W lanes; m1: the single-particle sum orders (numpy's gemv)."""

    @njit(inline="always", **_INLINE_OPTS)
    def sincos_row(T: np.ndarray, src: int, ds: int, dc: int) -> None:
        for j in range(W):
            s, c = _fk.sincos(T[src + j])
            T[ds + j] = s
            T[dc + j] = c

    def make_step(noisy: bool):
        @njit(**_INLINE_OPTS)
        def step_tile(T: np.ndarray, K: np.ndarray) -> None:
            """One model step (dynamics._step_t) of the W particles in rows _TX.. under rows
            _TU.. (and the noise rows _TN.. when noisy) into rows _TO..; sin, cos in _TS, _TC."""
            _prefer_512()
            sincos_row(T, (_TX + 6) * W, _TS * W, _TC * W)
            sincos_row(T, (_TX + 7) * W, (_TS + 1) * W, (_TC + 1) * W)
            sincos_row(T, (_TX + 8) * W, (_TS + 2) * W, (_TC + 2) * W)
            dt, hd2, hdt, pl = K[_DT], K[_HALF_DT2], K[_HALF_DT], K[_PL]
            fmax, neg_inv_m, grav, s2max, oml = (
                K[_FMAX], K[_NEG_INV_M], K[_G], K[_S2MAX], K[_OML]
            )  # fmt: skip
            gy0, gy1, gy2 = K[_GYRO], K[_GYRO + 1], K[_GYRO + 2]
            lm0, lm1, lm2 = K[_LMD], K[_LMD + 1], K[_LMD + 2]
            ig0, ig1, ig2 = K[_IGJ], K[_IGJ + 1], K[_IGJ + 2]
            dr0, dr1, dr2 = K[_DRAG], K[_DRAG + 1], K[_DRAG + 2]
            ij0, ij1, ij2 = K[_INV_J], K[_INV_J + 1], K[_INV_J + 2]
            gn0, gn1, gn2 = K[_GAIN], K[_GAIN + 1], K[_GAIN + 2]
            dc0, dc1, dc2 = K[_DECAY], K[_DECAY + 1], K[_DECAY + 2]
            ai0, ai1, ai2, ai3 = (
                _row4(K, _AINV), _row4(K, _AINV + 4), _row4(K, _AINV + 8), _row4(K, _AINV + 12)
            )  # fmt: skip
            am0, am1, am2, am3 = (
                _row4(K, _A), _row4(K, _A + 4), _row4(K, _A + 8), _row4(K, _A + 12)
            )  # fmt: skip
            for j in range(W):
                r0, r1, r2 = T[(_TX + 9) * W + j], T[(_TX + 10) * W + j], T[(_TX + 11) * W + j]
                s0, s1, s2 = T[_TS * W + j], T[(_TS + 1) * W + j], T[(_TS + 2) * W + j]
                c0, c1, c2 = T[_TC * W + j], T[(_TC + 1) * W + j], T[(_TC + 2) * W + j]
                g0 = (r1 * r2) * gy0
                g1 = (r2 * r0) * gy1
                g2 = (r0 * r1) * gy2
                d0 = T[_TU * W + j] * fmax
                d1 = (r0 * lm0 + oml * T[(_TU + 1) * W + j]) * ig0 + g0
                d2 = (r1 * lm1 + oml * T[(_TU + 2) * W + j]) * ig1 + g1
                d3 = (r2 * lm2 + oml * T[(_TU + 3) * W + j]) * ig2 + g2
                e0 = _dot4(ai0, d0, d1, d2, d3, m1)
                e1 = _dot4(ai1, d0, d1, d2, d3, m1)
                e2 = _dot4(ai2, d0, d1, d2, d3, m1)
                e3 = _dot4(ai3, d0, d1, d2, d3, m1)
                q0 = _np_min(_np_max(e0, 0.0), s2max)
                q1 = _np_min(_np_max(e1, 0.0), s2max)
                q2 = _np_min(_np_max(e2, 0.0), s2max)
                q3 = _np_min(_np_max(e3, 0.0), s2max)
                w0 = _dot4(am0, q0, q1, q2, q3, m1)
                w1 = _dot4(am1, q0, q1, q2, q3, m1)
                w2 = _dot4(am2, q0, q1, q2, q3, m1)
                w3 = _dot4(am3, q0, q1, q2, q3, m1)
                neg_f = w0 * neg_inv_m
                spcr = s1 * c0
                v0, v1, v2 = T[(_TX + 3) * W + j], T[(_TX + 4) * W + j], T[(_TX + 5) * W + j]
                a0 = (c2 * spcr + s2 * s0) * neg_f - dr0 * v0
                a1 = (s2 * spcr - c2 * s0) * neg_f - dr1 * v1
                a2 = ((c1 * c0) * neg_f + grav) - dr2 * v2
                h0 = (w1 - g0) * ij0
                h1 = (w2 - g1) * ij1
                h2 = (w3 - g2) * ij2
                if noisy:
                    a0 += T[_TN * W + j]
                    a1 += T[(_TN + 1) * W + j]
                    a2 += T[(_TN + 2) * W + j]
                    h0 += T[(_TN + 3) * W + j]
                    h1 += T[(_TN + 4) * W + j]
                    h2 += T[(_TN + 5) * W + j]
                T[_TO * W + j] = (a0 * hd2 + T[_TX * W + j]) + dt * v0
                T[(_TO + 1) * W + j] = (a1 * hd2 + T[(_TX + 1) * W + j]) + dt * v1
                T[(_TO + 2) * W + j] = (a2 * hd2 + T[(_TX + 2) * W + j]) + dt * v2
                T[(_TO + 3) * W + j] = a0 * dt + v0
                T[(_TO + 4) * W + j] = a1 * dt + v1
                T[(_TO + 5) * W + j] = a2 * dt + v2
                n0 = h0 * gn0 + dc0 * r0
                n1 = h1 * gn1 + dc1 * r1
                n2 = h2 * gn2 + dc2 * r2
                T[(_TO + 9) * W + j] = n0
                T[(_TO + 10) * W + j] = n1
                T[(_TO + 11) * W + j] = n2
                i0 = (r0 + n0) * hdt
                i1 = (r1 + n1) * hdt
                i2 = (r2 + n2) * hdt
                a = i1 * s0 + i2 * c0
                T[(_TO + 6) * W + j] = (a * (s1 / c1) + i0) + T[(_TX + 6) * W + j]
                pitch = (i1 * c0 - i2 * s0) + T[(_TX + 7) * W + j]
                T[(_TO + 7) * W + j] = _np_max(_np_min(pitch, pl), -pl)
                T[(_TO + 8) * W + j] = a / c1 + T[(_TX + 8) * W + j]

        return step_tile

    @njit(**_INLINE_OPTS)
    def distance_tile(T: np.ndarray, R: np.ndarray) -> None:
        """d of eq. 28 (``distance_into``) of the positions in rows _TO.._TO + 2 into row _TD
        (row _TD + 1 is overwritten)."""
        _prefer_512()
        px, py, pz = _TO * W, (_TO + 1) * W, (_TO + 2) * W
        od, oe = _TD * W, (_TD + 1) * W
        rr0, rr1, rr2 = R[_RR], R[_RR + 1], R[_RR + 2]
        if R[_RHAS_DIR] == 0.0:
            for j in range(W):
                dn = T[px + j] - rr0
                de = T[py + j] - rr1
                vert = T[pz + j] - rr2
                T[od + j] = math.sqrt((vert * vert + dn * dn) + de * de)
            return
        ry0, ry1, nits, ydiff = R[_RY], R[_RY + 1], R[_RNEG_INV_TS], R[_RYDIFF]
        f00, f01, f10, f11 = R[_RFRAME], R[_RFRAME + 1], R[_RFRAME + 2], R[_RFRAME + 3]
        for j in range(W):
            e0 = T[px + j] - ry0
            e1 = T[py + j] - ry1
            if m1:  # numpy's gemv
                al0 = _fma(f00, e0, f01 * e1)
            else:
                al0 = _fma(f01, e1, f00 * e0)
            T[oe + j] = _np_max(al0, 0.0) * nits
            T[od + j] = al0
        for j in range(W):
            T[oe + j] = _fk.exp(T[oe + j])
        for j in range(W):
            al0 = T[od + j]
            e0 = T[px + j] - ry0
            e1 = T[py + j] - ry1
            if m1:
                al1 = _fma(f10, e0, f11 * e1)
            else:
                al1 = _fma(f11, e1, f10 * e0)
            behind = _np_min(al0, 0.0)
            vert = (T[pz + j] - rr2) - T[oe + j] * ydiff
            T[od + j] = math.sqrt((vert * vert + al1 * al1) + behind * behind)

    return make_step(False), make_step(True), distance_tile


@intrinsic
def _copy_f8(typingctx, dst, doff, src, soff, n):
    """dst[doff:doff + n] = src[soff:soff + n] for two 1-D float64 arrays that do not overlap
    (one is a tile): llvm.memcpy, which LLVM expands into vector moves when n is a constant."""
    sig = types.void(dst, doff, src, soff, n)

    def codegen(context, builder, signature, args):
        d = context.make_array(signature.args[0])(context, builder, args[0])
        s = context.make_array(signature.args[2])(context, builder, args[2])
        dp = builder.gep(d.data, [args[1]])
        sp = builder.gep(s.data, [args[3]])
        cgutils.raw_memcpy(builder, dp, sp, args[4], 8, align=8)
        return context.get_dummy_value()

    return sig, codegen


@njit(inline="always", **_INLINE_OPTS)
def _load_rows(T: np.ndarray, W: int, row: int, src: np.ndarray, c0: int, w: int) -> None:
    """Tile rows row.. (W lanes each) = src[:, c0:c0 + w], the lanes past w zeroed."""
    for r in range(src.shape[0]):
        o = (row + r) * W
        if w == W:
            _copy_f8(T, o, src[r], c0, W)
        else:
            _copy_f8(T, o, src[r], c0, w)
            for j in range(w, W):
                T[o + j] = 0.0


@njit(inline="always", **_INLINE_OPTS)
def _fill_rows(T: np.ndarray, W: int, row: int, col: np.ndarray) -> None:
    """Tile rows row.. = the column col (K, 1) in every lane."""
    for r in range(col.shape[0]):
        o = (row + r) * W
        v = col[r, 0]
        for j in range(W):
            T[o + j] = v


@njit(inline="always", **_INLINE_OPTS)
def _store_rows(T: np.ndarray, W: int, row: int, dst: np.ndarray, c0: int, w: int) -> None:
    """dst[:, c0:c0 + w] = the first w lanes of tile rows row.."""
    for r in range(dst.shape[0]):
        if w == W:
            _copy_f8(dst[r], c0, T, (row + r) * W, W)
        else:
            _copy_f8(dst[r], c0, T, (row + r) * W, w)


_step_w, _step_noisy_w, _distance_w = _tile_kernels(_TW, False)
_step_1, _step_noisy_1, _distance_1 = _tile_kernels(1, True)


@njit(
    "void(float64[:, ::1], float64[:, ::1], float64[:, ::1], int64, float64[::1], float64[:, ::1])",
    **_OPTS,
)
def step_into(
    xt: np.ndarray,
    ut: np.ndarray,
    nt: np.ndarray,
    noise_mode: int,
    K: np.ndarray,
    out: np.ndarray,
) -> None:
    """One model step (dynamics._step_t) of xt (12, M) under ut (4, M) into out (12, M), on
    tiles of _TW particles (one particle when M = 1); sin and cos are fma_kernel.sincos whatever
    K[_TRIG] says (it picks the numpy reference's)."""
    m = xt.shape[1]
    if m == 1:
        T = np.empty(_T_ROWS)
        _load_rows(T, 1, _TX, xt, 0, 1)
        _load_rows(T, 1, _TU, ut, 0, 1)
        if noise_mode == NOISE_NONE:
            _step_1(T, K)
        else:
            _load_rows(T, 1, _TN, nt, 0, 1)
            _step_noisy_1(T, K)
        _store_rows(T, 1, _TO, out, 0, 1)
        return
    W = _TW
    T = np.empty(_T_ROWS * W)
    if noise_mode == NOISE_COLUMN:
        _fill_rows(T, W, _TN, nt)
    for c0 in range(0, m, W):
        w = min(W, m - c0)
        _load_rows(T, W, _TX, xt, c0, w)
        _load_rows(T, W, _TU, ut, c0, w)
        if noise_mode == NOISE_NONE:
            _step_w(T, K)
        else:
            if noise_mode == NOISE_FULL:
                _load_rows(T, W, _TN, nt, c0, w)
            _step_noisy_w(T, K)
        _store_rows(T, W, _TO, out, c0, w)


@njit("void(float64[:, ::1], float64[::1], float64[::1], float64[::1])", **_OPTS)
def distance_into(rows: np.ndarray, R: np.ndarray, out: np.ndarray, scratch: np.ndarray) -> None:
    """d of eq. 28 (Reference.distance_rows) of positions rows (>= 3, M) into out (M,), on the
    tiles of ``step_into`` (scratch (M,) is not used: kept for the callers)."""
    m = rows.shape[1]
    pos = rows[:3]
    if m == 1:
        T = np.empty(_T_ROWS)
        _load_rows(T, 1, _TO, pos, 0, 1)
        _distance_1(T, R)
        out[0] = T[_TD]
        return
    W = _TW
    T = np.empty(_T_ROWS * W)
    for c0 in range(0, m, W):
        w = min(W, m - c0)
        _load_rows(T, W, _TO, pos, c0, w)
        _distance_w(T, R)
        _copy_f8(out, c0, T, _TD * W, w)


@njit(inline="always", **_INLINE_OPTS)
def _rollout(xt0, inputs, noise, noise_mode, K, R, lam, states, cost, keep: bool) -> None:
    """``rollout_into`` (keep: states (N_P + 1, 12, M) receives every step) or
    ``rollout_cost_into`` (states (2, 12, M) is a ping-pong work buffer)."""
    n = inputs.shape[0]
    m = xt0.shape[1]
    if keep:
        states[0] = xt0
    if m == 1:
        W = 1
    else:
        W = _TW
    T = np.empty(_T_ROWS * W)
    if noise_mode == NOISE_COLUMN:
        _fill_rows(T, W, _TN, noise[0])
    for c0 in range(0, m, W):
        w = min(W, m - c0)
        _load_rows(T, W, _TO, xt0[:3], c0, w)
        if m == 1:
            _distance_1(T, R)
        else:
            _distance_w(T, R)
        for j in range(w):
            cost[c0 + j] = lam * T[_TD * W + j]
    fin = xt0
    for k in range(n):
        if keep:
            cur = states[k]
            nxt = states[k + 1]
        else:
            cur = xt0 if k == 0 else states[(k - 1) % 2]
            nxt = states[k % 2]
        u = inputs[k]
        for c0 in range(0, m, W):
            w = min(W, m - c0)
            _load_rows(T, W, _TX, cur, c0, w)
            _load_rows(T, W, _TU, u, c0, w)
            if noise_mode == NOISE_FULL:
                _load_rows(T, W, _TN, noise[k], c0, w)
            if m == 1:
                if noise_mode == NOISE_NONE:
                    _step_1(T, K)
                else:
                    _step_noisy_1(T, K)
                _distance_1(T, R)
            else:
                if noise_mode == NOISE_NONE:
                    _step_w(T, K)
                else:
                    _step_noisy_w(T, K)
                _distance_w(T, R)
            _store_rows(T, W, _TO, nxt, c0, w)
            for j in range(w):
                cost[c0 + j] += lam * T[_TD * W + j]
        fin = nxt
    wt = 1.0 - lam
    for j in range(m):
        e0 = R[_RR] - fin[0, j]
        e1 = R[_RR + 1] - fin[1, j]
        e2 = R[_RR + 2] - fin[2, j]
        if m == 1:  # numpy's einsum on one column
            ss = (e0 * e0 + e2 * e2) + e1 * e1
        else:
            ss = (e0 * e0 + e1 * e1) + e2 * e2
        cost[j] += wt * math.sqrt(ss)


_ROLLOUT_SIG = (
    "void(float64[:, ::1], float64[:, :, ::1], float64[:, :, ::1], int64, float64[::1], "
    "float64[::1], float64, float64[:, :, ::1], float64[::1])"
)


@njit(_ROLLOUT_SIG, **_OPTS)
def rollout_into(
    xt0: np.ndarray,
    inputs: np.ndarray,
    noise: np.ndarray,
    noise_mode: int,
    K: np.ndarray,
    R: np.ndarray,
    lam: float,
    states: np.ndarray,
    cost: np.ndarray,
) -> None:
    """The improved planner's rollouts: from xt0 (12, M) under inputs (N_P, 4, M) with noise
    (N_P, 6, M) (NOISE_FULL) or noise[0] (6, 1) every step (NOISE_COLUMN); states (N_P + 1, 12, M)
    receives xt0 and every step; cost (M,) the eq. 29 cost (PathCost, same order of operations).
    Step by step, each on tiles of _TW particles with its distance computed on the tile."""
    _rollout(xt0, inputs, noise, noise_mode, K, R, lam, states, cost, True)


@njit(_ROLLOUT_SIG, **_OPTS)
def rollout_cost_into(
    xt0: np.ndarray,
    inputs: np.ndarray,
    noise: np.ndarray,
    noise_mode: int,
    K: np.ndarray,
    R: np.ndarray,
    lam: float,
    work: np.ndarray,
    cost: np.ndarray,
) -> None:
    """``rollout_into``'s cost (M,) alone, the states kept only in work (2, 12, M): the same
    operations without writing the (N_P + 1, 12, M) states out (at M = 1000 that write is 3.9
    MB per plan, most of it a round trip to memory)."""
    _rollout(xt0, inputs, noise, noise_mode, K, R, lam, work, cost, False)


@njit("boolean(float64[::1], float64[::1], float64[:, ::1], float64[:, ::1])", **_OPTS)
def interp_columns_into(x: np.ndarray, xp: np.ndarray, fp: np.ndarray, out: np.ndarray) -> bool:
    """out[:, c] = np.interp(x, xp, fp[:, c]) for every column c of fp (K, C), x (N,), out
    (N, C), bit for bit: numpy's compiled_base.c arr_interp (slopes (fp[j+1] - fp[j]) /
    (xp[j+1] - xp[j]), then slope (x - xp[j]) + fp[j], the other end where that is NaN, fp[j]
    where x == xp[j], the end values outside). False, out untouched, unless xp is strictly
    increasing with K >= 2 (then the interval of each x is unique, whatever numpy's search)."""
    nk = xp.size
    if nk < 2:
        return False
    for i in range(nk - 1):
        if not xp[i] < xp[i + 1]:
            return False
    nc = fp.shape[1]
    for i in range(x.size):
        xv = x[i]
        if xv != xv:
            for c in range(nc):
                out[i, c] = xv
            continue
        if xv > xp[nk - 1]:
            j = nk
        elif xv < xp[0]:
            j = -1
        else:
            j = 0
            while j + 1 < nk and xp[j + 1] <= xv:
                j += 1
        for c in range(nc):
            if j == -1:
                out[i, c] = fp[0, c]
            elif j >= nk - 1:
                out[i, c] = fp[nk - 1, c]
            elif xp[j] == xv:
                out[i, c] = fp[j, c]
            else:
                slope = (fp[j + 1, c] - fp[j, c]) / (xp[j + 1] - xp[j])
                r = slope * (xv - xp[j]) + fp[j, c]
                if r != r:
                    r = slope * (xv - xp[j + 1]) + fp[j + 1, c]
                    if r != r and fp[j, c] == fp[j + 1, c]:
                        r = fp[j, c]
                out[i, c] = r
    return True


def pack_consts(c: object, sc: object, dt: float, trig: str = "libm") -> np.ndarray:
    """The constants vector of dynamics' _Consts c and _StepConsts sc for step size dt, with
    the sin/cos ``trig`` ("libm" or "poly", dynamics.TRIGS)."""
    K = np.zeros(N_CONSTS)
    K[_FMAX] = c.fmax  # type: ignore[attr-defined]
    K[_NEG_INV_M] = -c.inv_m  # type: ignore[attr-defined]
    K[_G] = c.g  # type: ignore[attr-defined]
    K[_DRAG : _DRAG + 3] = c.drag_over_m.ravel()  # type: ignore[attr-defined]
    K[_INV_J : _INV_J + 3] = c.inv_j.ravel()  # type: ignore[attr-defined]
    K[_GYRO : _GYRO + 3] = c.gyro.ravel()  # type: ignore[attr-defined]
    K[_S2MAX] = c.s2_max  # type: ignore[attr-defined]
    K[_LMD : _LMD + 3] = sc.lag_minus_decay.ravel()  # type: ignore[attr-defined]
    K[_OML] = sc.one_minus_lag  # type: ignore[attr-defined]
    K[_IGJ : _IGJ + 3] = sc.inv_gain_j.ravel()  # type: ignore[attr-defined]
    K[_GAIN : _GAIN + 3] = sc.gain.ravel()  # type: ignore[attr-defined]
    K[_DECAY : _DECAY + 3] = sc.decay.ravel()  # type: ignore[attr-defined]
    K[_DT] = dt
    K[_HALF_DT2] = 0.5 * dt * dt
    K[_HALF_DT] = 0.5 * dt
    K[_PL] = PITCH_LIMIT_RAD
    K[_AINV : _AINV + 16] = np.asarray(c.a_inv).ravel()  # type: ignore[attr-defined]
    K[_A : _A + 16] = np.asarray(c.a).ravel()  # type: ignore[attr-defined]
    K[_TRIG] = TRIG_POLY if trig == "poly" else TRIG_LIBM
    return K


def pack_reference(start_ned_m: np.ndarray, target_ned_m: np.ndarray, ts_m: float,
                   direction: np.ndarray) -> np.ndarray:  # fmt: skip
    """The reference vector of a Reference (eq. 27): start, target, -1/T_s, frame (one array
    built from a list: the controller packs one per step, the start being the measurement)."""
    y0, y1, y2 = start_ned_m.tolist()
    r0, r1, r2 = target_ned_m.tolist()
    c, s = direction.tolist()
    has_dir = 1.0 if (c != 0.0 or s != 0.0) else 0.0
    return np.array([y0, y1, y2, r0, r1, r2, -1.0 / ts_m, has_dir, c, s, -s, c, y2 - r2])


EMPTY_NOISE = np.zeros((6, 1))
EMPTY_NOISE3 = np.zeros((1, 6, 1))
