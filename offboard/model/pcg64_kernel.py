# mypy: disable-error-code="call-overload, call-arg, var-annotated, misc, no-untyped-def"
"""numpy's PCG64 and its ziggurat normal draws, inline in compiled code: every normal draw of
the numba backend.

These kernels run numpy's PCG64 (pcg64.h) and numpy's ziggurat (distributions.c
``random_standard_normal``, as numba's port of it) on the Generator's own state
(``Pcg64Stream`` reads it and writes it back). The integers, their order and the Generator's
state after are numpy's; the ziggurat's rare paths (about 1 draw in 80: the wedges and the
tail) take their exp and log1p from ``offboard.model.fma_kernel``, not libm, so a draw there
may differ from numpy's in its last bits (tests/test_core_kernel.py: within 4 ulp), and is the
same on every CPU. numpy's own ziggurat calls libm there, whose FMA and SSE2 variants differ.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from llvmlite import ir as _ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.random import _constants as _zig

from offboard.model import fma_kernel as _fk
from offboard.model.kernel import (
    _INLINE_OPTS,
    _OPTS,
    _copy_f8,
    _np_max,
    _np_min,
    _prefer_512,
)

# numpy's PCG64 (pcg64.h: 128-bit LCG, XSL-RR output) and numpy's ziggurat normal
# (distributions.c random_standard_normal, as numba's port of it), inline: the LCG's serial
# multiply chain is split into four interleaved chains (each a jump of four steps), which makes
# the draws about twice as fast as numba's Generator, whose every draw is an indirect call into
# numpy's pcg64_next64. The same integers, so the same normals, in the same order; the caller
# reads the bit generator's state before and writes it back after (``Pcg64Stream``).
PCG64_MULT = (2549297995355413924 << 64) + 4865540595714422341  # PCG_DEFAULT_MULTIPLIER_128
_U128 = (1 << 128) - 1
_U64 = (1 << 64) - 1
_PCG_BLOCK = 256  # raw draws generated ahead (a multiple of 64)
# numpy's ziggurat tables (numba's copy, which numba's own Generator draws with).
_ZIG_WI, _ZIG_KI, _ZIG_FI = _zig.wi_double, _zig.ki_double, _zig.fi_double
_ZIG_R, _ZIG_INV_R = _zig.ziggurat_nor_r, _zig.ziggurat_nor_inv_r
_SIGNS = np.array([1.0, -1.0])


@intrinsic
def _u128_affine(typingctx, h, lo, mh, ml, ch, cl):
    """(h, lo) * (mh, ml) + (ch, cl) mod 2^128, each 128-bit number as (high, low) uint64."""
    u64 = types.uint64
    sig = types.UniTuple(u64, 2)(u64, u64, u64, u64, u64, u64)

    def codegen(context, builder, signature, args):
        i128, i64 = _ir.IntType(128), _ir.IntType(64)

        def wide(hi, low):
            top = builder.shl(builder.zext(hi, i128), _ir.Constant(i128, 64))
            return builder.or_(top, builder.zext(low, i128))

        s = builder.add(builder.mul(wide(args[0], args[1]), wide(args[2], args[3])),
                        wide(args[4], args[5]))  # fmt: skip
        low = builder.trunc(s, i64)
        hi = builder.trunc(builder.lshr(s, _ir.Constant(i128, 64)), i64)
        return context.make_tuple(builder, signature.return_type, [hi, low])

    return sig, codegen


@intrinsic
def _cttz(typingctx, x):
    """The number of trailing zero bits of the uint64 x (64 for 0)."""
    sig = types.uint64(types.uint64)

    def codegen(context, builder, signature, args):
        i64, i1 = _ir.IntType(64), _ir.IntType(1)
        fn = cgutils.get_or_insert_function(
            builder.module, _ir.FunctionType(i64, [i64, i1]), "llvm.cttz.i64"
        )
        return builder.call(fn, [args[0], _ir.Constant(i1, 0)])

    return sig, codegen


@intrinsic
def _xsl_rr(typingctx, h, lo):
    """PCG's XSL-RR output of the 128-bit state (h, lo): rotr64(h ^ lo, h >> 58)."""
    u64 = types.uint64
    sig = u64(u64, u64)

    def codegen(context, builder, signature, args):
        i64 = _ir.IntType(64)
        x = builder.xor(args[0], args[1])
        rot = builder.lshr(args[0], _ir.Constant(i64, 58))
        fshr = cgutils.get_or_insert_function(
            builder.module, _ir.FunctionType(i64, [i64, i64, i64]), "llvm.fshr.i64"
        )
        return builder.call(fshr, [x, x, rot])  # rotate right by rot

    return sig, codegen


@intrinsic
def _noinline(typingctx):
    """Mark the function being compiled noinline (LLVM keeps it a call): a rarely taken path
    then leaves the caller's hot loop its registers."""

    def codegen(context, builder, signature, args):
        builder.function.attributes.add("noinline")
        return context.get_dummy_value()

    return types.void(), codegen


@njit(**_INLINE_OPTS)
def _pcg_refill(
    chains: np.ndarray,
    jump: np.ndarray,
    raw: np.ndarray,
    sh: np.ndarray,
    sl: np.ndarray,
    xs: np.ndarray,
    ok: np.ndarray,
    rej: np.ndarray,
) -> None:
    """The next _PCG_BLOCK outputs into raw, their states into (sh, sl); chains (8,) holds the
    states of the next four outputs (high, low pairs) and is advanced by four steps each.
    xs, ok: each output's ziggurat value on the fast path and whether it is accepted there
    (a loop LLVM vectorizes); rej (_PCG_BLOCK / 64,): the rejected ones as bits."""
    _noinline()
    _prefer_512()
    mh, ml, ch, cl = jump[0], jump[1], jump[2], jump[3]
    h0, l0, h1, l1 = chains[0], chains[1], chains[2], chains[3]
    h2, l2, h3, l3 = chains[4], chains[5], chains[6], chains[7]
    for b in range(0, _PCG_BLOCK, 4):
        raw[b] = _xsl_rr(h0, l0)
        raw[b + 1] = _xsl_rr(h1, l1)
        raw[b + 2] = _xsl_rr(h2, l2)
        raw[b + 3] = _xsl_rr(h3, l3)
        sh[b], sl[b], sh[b + 1], sl[b + 1] = h0, l0, h1, l1
        sh[b + 2], sl[b + 2], sh[b + 3], sl[b + 3] = h2, l2, h3, l3
        h0, l0 = _u128_affine(h0, l0, mh, ml, ch, cl)
        h1, l1 = _u128_affine(h1, l1, mh, ml, ch, cl)
        h2, l2 = _u128_affine(h2, l2, mh, ml, ch, cl)
        h3, l3 = _u128_affine(h3, l3, mh, ml, ch, cl)
    chains[0], chains[1], chains[2], chains[3] = h0, l0, h1, l1
    chains[4], chains[5], chains[6], chains[7] = h2, l2, h3, l3
    for b in range(_PCG_BLOCK):
        r = raw[b]
        idx = r & np.uint64(0xFF)
        r = r >> np.uint64(8)
        rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
        # x = -x when the sign bit is set, as a product by -1.0 (the same bits, no branch).
        xs[b] = (rabs * _ZIG_WI[idx]) * _SIGNS[r & np.uint64(1)]
        ok[b] = rabs < _ZIG_KI[idx]
    for w in range(_PCG_BLOCK // 64):
        bits = np.uint64(0)
        for b in range(64):
            bits |= np.uint64(0 if ok[64 * w + b] else 1) << np.uint64(b)
        rej[w] = bits


@njit(inline="always", **_INLINE_OPTS)
def _pcg_begin(state: np.ndarray, jump: np.ndarray) -> tuple:
    """The draws' workspace from the PCG64 state (4,): the four chains at the next four
    states, an empty block of raw draws (with their states, fast-path values and verdicts) and
    the cursor [position in the block, position of the last draw used]."""
    mh, ml = jump[4], jump[5]
    ih, il = state[2], state[3]
    chains = np.empty(8, dtype=np.uint64)
    h, lo = state[0], state[1]
    for i in range(4):
        h, lo = _u128_affine(h, lo, mh, ml, ih, il)
        chains[2 * i] = h
        chains[2 * i + 1] = lo
    raw = np.empty(_PCG_BLOCK, dtype=np.uint64)
    sh = np.empty(_PCG_BLOCK, dtype=np.uint64)
    sl = np.empty(_PCG_BLOCK, dtype=np.uint64)
    xs = np.empty(_PCG_BLOCK)
    ok = np.empty(_PCG_BLOCK, dtype=np.bool_)
    rej = np.empty(_PCG_BLOCK // 64, dtype=np.uint64)
    cur = np.array([_PCG_BLOCK, -1])
    return chains, raw, sh, sl, xs, ok, rej, cur


@njit(inline="always", **_INLINE_OPTS)
def _pcg_end(state: np.ndarray, work: tuple) -> None:
    """Write the state of the last draw used back into state[0:2]."""
    sh, sl, cur = work[2], work[3], work[7]
    last = cur[1]
    if last >= 0:
        state[0] = sh[last]
        state[1] = sl[last]


@njit(**_INLINE_OPTS)
def _pcg_normals(work: tuple, jump: np.ndarray, out: np.ndarray) -> None:
    """out (n,) = the next n standard normals of the workspace's stream (numpy's ziggurat)."""
    chains, raw, sh, sl, xs, ok, rej, cur = work
    pos = cur[0]
    last = cur[1]
    inv53 = 1.0 / 9007199254740992.0
    n = out.size
    k = 0
    while k < n:
        if pos == _PCG_BLOCK:
            _pcg_refill(chains, jump, raw, sh, sl, xs, ok, rej)
            pos = 0
        if ok[pos]:  # a run of draws accepted on the fast path, copied as one
            w = pos >> 6
            after = rej[w] >> np.uint64(pos & 63)  # the rejections from pos to the word's end
            e = 64 * (w + 1) if after == 0 else pos + int(_cttz(after))
            e = min(e, pos + (n - k))
            _copy_f8(out, k, xs, pos, e - pos)
            k += e - pos
            last = e - 1
            pos = e
            continue
        r = raw[pos]
        x = xs[pos]
        last = pos
        pos += 1
        idx = r & np.uint64(0xFF)
        rabs = (r >> np.uint64(9)) & np.uint64(0x000FFFFFFFFFFFFF)
        # The ziggurat's rare paths draw doubles from the same stream (next_double).
        if idx == 0:
            while True:
                if pos == _PCG_BLOCK:
                    _pcg_refill(chains, jump, raw, sh, sl, xs, ok, rej)
                    pos = 0
                u1 = (raw[pos] >> np.uint64(11)) * inv53
                last = pos
                pos += 1
                xx = -_ZIG_INV_R * _fk.log1p(-u1)
                if pos == _PCG_BLOCK:
                    _pcg_refill(chains, jump, raw, sh, sl, xs, ok, rej)
                    pos = 0
                u2 = (raw[pos] >> np.uint64(11)) * inv53
                last = pos
                pos += 1
                yy = -_fk.log1p(-u2)
                if yy + yy > xx * xx:
                    if (rabs >> np.uint64(8)) & np.uint64(1):
                        out[k] = -(_ZIG_R + xx)
                    else:
                        out[k] = _ZIG_R + xx
                    k += 1
                    break
        else:
            if pos == _PCG_BLOCK:
                _pcg_refill(chains, jump, raw, sh, sl, xs, ok, rej)
                pos = 0
            u = (raw[pos] >> np.uint64(11)) * inv53
            last = pos
            pos += 1
            if ((_ZIG_FI[idx - np.uint64(1)] - _ZIG_FI[idx]) * u + _ZIG_FI[idx]) < _fk.exp(
                -0.5 * x * x
            ):
                out[k] = x
                k += 1
    cur[0] = pos
    cur[1] = last


@njit(types.void(types.uint64[::1], types.uint64[::1], types.float64[::1]), **_OPTS)
def pcg64_standard_normal_into(state: np.ndarray, jump: np.ndarray, out: np.ndarray) -> None:
    """out (n,) = ``Generator(PCG64).standard_normal(n)`` from the PCG64 state (4,) = [state
    high, low, inc high, low] as uint64, advanced in place past the draws used; jump (6,) =
    ``pcg64_jump(inc)``: [M^4 high, low, C4 high, low, M high, low] for the four-step chains."""
    work = _pcg_begin(state, jump)
    _pcg_normals(work, jump, out)
    _pcg_end(state, work)


@njit(
    types.void(
        types.uint64[::1],
        types.uint64[::1],
        types.float64[::1],
        types.float64,
        types.float64[:, ::1],
        types.float64[::1],
        types.float64[::1],
        types.float64[:, :, ::1],
    ),
    **_OPTS,
)
def smooth_inputs_pcg64_into(
    state: np.ndarray,
    jump: np.ndarray,
    std: np.ndarray,
    beta: float,
    nominal: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    inputs: np.ndarray,
) -> None:
    """The improved planner's sampled inputs (N_P, 4, M): nominal (N_P, 4) plus AR(1)
    perturbations eps_j = beta eps_{j-1} + sqrt(1 - beta^2) z_j, z = N(0, 1) * std (4,) drawn
    (N_P, 4, M) in C order from the inline PCG64 (the Generator's own state, ``Pcg64Stream``),
    slot 0 unperturbed, clipped to [lo, hi] (4,): ``ImprovedPfMpcPlanner.plan``'s numpy lines.
    One pass per horizon step, its draws first; the step before's unclipped perturbations kept
    in a (4, M) buffer."""
    n, k, m = inputs.shape
    c = math.sqrt(1.0 - beta * beta)
    work = _pcg_begin(state, jump)
    z = np.empty(k * m)
    eps = np.empty((k, m))  # the unclipped perturbations of the step before
    for j in range(n):
        _pcg_normals(work, jump, z)  # step j's draws, in C order
        for i in range(k):
            s = std[i]
            nom = nominal[j, i]
            lo_i = lo[i]
            hi_i = hi[i]
            zi, ei, out = z[i * m : (i + 1) * m], eps[i], inputs[j, i]
            if j == 0:
                for p in range(m):
                    e = zi[p] * s
                    ei[p] = e
                    out[p] = _np_min(_np_max(nom + e, lo_i), hi_i)
            else:
                for p in range(m):
                    e = ei[p] * beta + c * (zi[p] * s)
                    ei[p] = e
                    out[p] = _np_min(_np_max(nom + e, lo_i), hi_i)
            inputs[j, i, 0] = _np_min(_np_max(nom + 0.0, lo_i), hi_i)  # slot 0: the nominal
    _pcg_end(state, work)


@njit(
    types.void(types.uint64[::1], types.uint64[::1], types.float64[::1], types.float64[:, :, ::1]),
    **_OPTS,
)
def normal_scaled_pcg64_into(
    state: np.ndarray, jump: np.ndarray, std: np.ndarray, out: np.ndarray
) -> None:
    """out (A, K, B) = standard normals (``pcg64_standard_normal_into``, C order) * std[:, None]
    for std (K,): ``z = rng.standard_normal(shape); z *= std[:, None]``."""
    a, k, b = out.shape
    pcg64_standard_normal_into(state, jump, out.reshape(out.size))
    for i in range(a):
        for c in range(k):
            s = std[c]
            for j in range(b):
                out[i, c, j] = out[i, c, j] * s


def pcg64_jump(inc: int) -> np.ndarray:
    """The constants of ``pcg64_standard_normal_into`` for a PCG64 of increment inc: four
    steps s -> M^4 s + inc (M^3 + M^2 + M + 1), and one step's M, as uint64 (high, low)."""
    m = PCG64_MULT
    m4 = pow(m, 4, 1 << 128)
    c4 = (inc * (1 + m + m * m + m * m * m)) & _U128
    words = (m4 >> 64, m4 & _U64, c4 >> 64, c4 & _U64, m >> 64, m & _U64)
    return np.array(words, dtype=np.uint64)


class Pcg64Stream:
    """The inline PCG64 draws on a numpy Generator's own PCG64: ``begin`` reads the bit
    generator's state into a (4,) uint64 vector for the kernel, ``end`` writes the advanced
    state back (the 32-bit buffer, has_uint32 and uinteger, untouched: the normals use 64-bit
    draws only)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._bg = rng.bit_generator
        self._vec = np.zeros(4, dtype=np.uint64)
        self._inc = -1
        self.jump = np.zeros(6, dtype=np.uint64)
        self._st: dict[str, Any] = {}

    @classmethod
    def for_generator(cls, rng: np.random.Generator) -> Pcg64Stream:
        """A stream on rng; ValueError unless rng runs numpy's PCG64 (``default_rng``)."""
        if type(rng.bit_generator) is not np.random.PCG64:
            name = type(rng.bit_generator).__name__
            raise ValueError(f"the numba backend draws from a PCG64 Generator, not {name}")
        return cls(rng)

    def normals(self, shape: tuple[int, ...], std: np.ndarray | None = None) -> np.ndarray:
        """rng.standard_normal(shape) (* std, broadcast on the last axis) from the inline
        draws: numpy's numbers but in the ziggurat's rare paths (module docstring)."""
        out = np.empty(shape)
        pcg64_standard_normal_into(self.begin(), self.jump, out.reshape(-1))
        self.end()
        if std is not None:
            out *= std
        return out

    def begin(self) -> np.ndarray:
        """The bit generator's state as the kernel's (4,) uint64 vector (advanced in place by
        the ``*_pcg64_into`` calls until ``end``)."""
        self._st = st = dict(self._bg.state)
        s, inc = st["state"]["state"], st["state"]["inc"]
        if inc != self._inc:
            self._inc = inc
            self.jump = pcg64_jump(inc)
        v = self._vec
        v[0], v[1], v[2], v[3] = s >> 64, s & _U64, inc >> 64, inc & _U64
        return v

    def end(self) -> None:
        """Write the advanced state back into the bit generator."""
        v = self._vec
        self._st["state"]["state"] = (int(v[0]) << 64) | int(v[1])
        self._bg.state = self._st
