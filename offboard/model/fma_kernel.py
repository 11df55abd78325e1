# mypy: disable-error-code="call-overload, call-arg, var-annotated, misc, no-untyped-def"
"""The elementary functions of the compiled kernels, written out: ``fma``, ``exp``, ``log``,
``log1p``, ``sincos`` and ``atan2`` for compiled code, from IEEE operations only (+, -, *, /,
sqrt, fused multiply-add, comparisons, bit casts): no libm, no SVML, no fastmath.

They are what make a flight's numbers the same on every CPU numba compiles for: IEEE defines
each of those operations to the last bit (``llvm.fma.f64`` is one rounding on any target; on a
CPU without FMA instructions LLVM calls the C library's ``fma``, which is exact by its
definition too), while libm's exp, log, sin and cos differ between its variants (glibc picks
FMA or SSE2 code per CPU) and numpy's between its SIMD targets.

Accuracy (tests/test_core_fma_kernel.py checks it against numpy over wide grids): exp, log and
log1p within 1 ulp of the correctly rounded value, sin and cos within 1 ulp over |x| <= 1e5
rad, atan2 within 2 ulp. Special values follow C99: exp(-inf) = 0, exp(inf) = inf, log(0) =
-inf, log(x < 0) = NaN, NaN in -> NaN out; sincos of inf or NaN is NaN.

Both packages' kernels inline these (``offboard.model.kernel``, ``sitl_stub.physics_kernel``);
importing this module compiles nothing, and both kernels' cache keys include this file and
offboard/model/rotations.py, whose sin/cos constants it compiles in (``kernel_support``).
"""

from __future__ import annotations

import math
from typing import Any

from llvmlite import ir as _ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from offboard.model import rotations as _rot

_OPTS = {"fastmath": False, "nogil": True, "error_model": "numpy", "inline": "always"}


@intrinsic
def fma(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    """a * b + c rounded once."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        d = _ir.DoubleType()
        fn = cgutils.get_or_insert_function(
            builder.module, _ir.FunctionType(d, [d, d, d]), "llvm.fma.f64"
        )
        return builder.call(fn, args)

    return sig, codegen


@intrinsic
def _bits(typingctx: Any, x: Any) -> Any:
    """The IEEE bits of the float64 x as an int64."""
    sig = types.int64(types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.bitcast(args[0], _ir.IntType(64))

    return sig, codegen


@intrinsic
def _from_bits(typingctx: Any, i: Any) -> Any:
    """The float64 whose IEEE bits are the int64 i."""
    sig = types.float64(types.int64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.bitcast(args[0], _ir.DoubleType())

    return sig, codegen


_INF = math.inf
_NAN = math.nan
_LN2_HI = float.fromhex("0x1.62e42fefa39efp-1")  # ln 2 rounded to double
_LN2_LO = float.fromhex("0x1.abc9e3b39803fp-56")  # ln 2 - _LN2_HI
_LN2_HI41 = float.fromhex("0x1.62e42fefa3000p-1")  # ln 2 to 41 bits: e * it is exact
_LN2_LO41 = float.fromhex("0x1.3de6af278ece6p-42")  # ln 2 - _LN2_HI41
_INV_LN2 = float.fromhex("0x1.71547652b82fep+0")
_SHIFT = 6755399441055744.0  # 1.5 * 2^52: (y + SHIFT) - SHIFT rounds y to an integer
_EXP_MAX = 709.782712893384  # above: exp overflows
_EXP_MIN = -745.1332191019412  # below: exp is 0
_SQRT2 = float.fromhex("0x1.6a09e667f3bcdp+0")
_TWO54 = 18014398509481984.0
_PI_HI = float.fromhex("0x1.921fb54442d18p+1")
_PI_LO = float.fromhex("0x1.1a62633145c07p-53")
_PIO2_HI = float.fromhex("0x1.921fb54442d18p+0")
_PIO2_LO = float.fromhex("0x1.1a62633145c07p-54")
_PIO4_HI = float.fromhex("0x1.921fb54442d18p-1")
_PIO4_LO = float.fromhex("0x1.1a62633145c07p-55")
_ATAN_HALF_HI = float.fromhex("0x1.dac670561bb4fp-2")  # atan(1/2)
_ATAN_HALF_LO = float.fromhex("0x1.a2b7f222f65e2p-56")

# Taylor coefficients 1/n! (exp: |r| <= ln2 / 2, r^14 / 14! < 0.05 ulp), 2 / (2k + 1) (log's
# atanh series: s^2 <= 0.0295) and (-1)^k / (2k + 1) (atan: |t| <= 1/4).
_E = tuple(1.0 / math.factorial(n) for n in range(2, 14))  # 1/2! .. 1/13!
_L = tuple(2.0 / (2 * k + 1) for k in range(1, 11))  # 2/3 .. 2/21
_A = tuple((-1.0) ** k / (2 * k + 1) for k in range(1, 14))  # -1/3 .. 1/27
_E2, _E3, _E4, _E5, _E6, _E7, _E8, _E9, _E10, _E11, _E12, _E13 = _E
_L1, _L2, _L3, _L4, _L5, _L6, _L7, _L8, _L9, _L10 = _L
_A1, _A2, _A3, _A4, _A5, _A6, _A7, _A8, _A9, _A10, _A11, _A12, _A13 = _A


@njit(**_OPTS)
def _scale2(y: float, k: int) -> float:
    """y * 2^k for y in [0.5, 2] and k in [-1080, 1030], one rounding (into subnormals)."""
    if k > 1023:
        return y * _from_bits(2046 << 52) * _from_bits(k << 52)  # 2^1023 2^(k - 1023)
    if k < -1000:
        return (y * _from_bits((k + 1000 + 1023) << 52)) * _from_bits((1023 - 1000) << 52)
    return y * _from_bits((k + 1023) << 52)


@njit(**_OPTS)
def exp(x: float) -> float:
    """e^x: x = k ln2 + r (exact for |r| <= ln2 / 2 with the fma), e^r - 1 by Taylor."""
    if x != x:
        return x
    if x > _EXP_MAX:
        return _INF
    if x < _EXP_MIN:
        return 0.0
    k = (x * _INV_LN2 + _SHIFT) - _SHIFT
    r = fma(-k, _LN2_LO, fma(-k, _LN2_HI, x))
    p = fma(_E13, r, _E12)
    p = fma(p, r, _E11)
    p = fma(p, r, _E10)
    p = fma(p, r, _E9)
    p = fma(p, r, _E8)
    p = fma(p, r, _E7)
    p = fma(p, r, _E6)
    p = fma(p, r, _E5)
    p = fma(p, r, _E4)
    p = fma(p, r, _E3)
    p = fma(p, r, _E2)
    return _scale2(1.0 + fma(p, r * r, r), int(k))


@njit(**_OPTS)
def _log_parts(x: float) -> tuple[float, float, float, float]:
    """x > 0 finite -> (e, f, h, t) with x = 2^e (1 + f), 1 + f in [sqrt(2)/2, sqrt(2)) and
    log(x) = e ln2 + f - h + t."""
    e = 0
    b = _bits(x)
    if b < (1 << 52):  # subnormal
        b = _bits(x * _TWO54)
        e = -54
    e += (b >> 52) - 1023
    m = _from_bits((b & ((1 << 52) - 1)) | (1023 << 52))
    if m > _SQRT2:
        m *= 0.5
        e += 1
    f = m - 1.0  # exact (Sterbenz)
    s = f / (2.0 + f)
    z = s * s
    r = fma(_L10, z, _L9)
    r = fma(r, z, _L8)
    r = fma(r, z, _L7)
    r = fma(r, z, _L6)
    r = fma(r, z, _L5)
    r = fma(r, z, _L4)
    r = fma(r, z, _L3)
    r = fma(r, z, _L2)
    r = fma(r, z, _L1) * z
    hfsq = 0.5 * f * f
    # log(1 + f) = 2 atanh(s) = f - hfsq + s (hfsq + r)
    return float(e), f, hfsq, s * (hfsq + r)


@njit(**_OPTS)
def log(x: float) -> float:
    """Natural log."""
    if x != x or x < 0.0:
        return _NAN
    if x == 0.0:
        return -_INF
    if x == _INF:
        return x
    dk, f, hfsq, t = _log_parts(x)
    return dk * _LN2_HI41 - ((hfsq - (t + dk * _LN2_LO41)) - f)


@njit(**_OPTS)
def log1p(x: float) -> float:
    """log(1 + x), accurate for small x: log(w) * x / (w - 1) with w = 1 + x rounded."""
    if x != x or x < -1.0:
        return _NAN
    if x == -1.0:
        return -_INF
    if x == _INF:
        return x
    w = 1.0 + x
    if w == 1.0:
        return x
    return log(w) * (x / (w - 1.0))


# sin and cos: fdlibm's polynomials after a Cody-Waite reduction by pi/2, with the constants of
# offboard.model.rotations.sincos (the same in numpy without the fmas), compiled in.
_TWO_OVER_PI = _rot.SINCOS_TWO_OVER_PI
_PIO2_1 = _rot.SINCOS_PIO2_1  # first 33 bits of pi/2: k * PIO2_1 is exact
_PIO2_2 = _rot.SINCOS_PIO2_2  # the next 33 bits: k * PIO2_2 is exact
_PIO2_2T = _rot.SINCOS_PIO2_2T  # pi/2 - PIO2_1 - PIO2_2
_S1, _S2, _S3, _S4, _S5, _S6 = _rot.SINCOS_S
_C1, _C2, _C3, _C4, _C5, _C6 = _rot.SINCOS_C


@njit(**_OPTS)
def sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x): x = k pi/2 + r + y (|r| <= pi/4, y below r's last place), the
    quadrant k mod 4 picks and signs the two polynomials. No branch on the data but the
    selects, so a loop of them vectorizes."""
    k = (x * _TWO_OVER_PI + _SHIFT) - _SHIFT
    t = x - k * _PIO2_1
    w = k * _PIO2_2
    r0 = t - w
    w = k * _PIO2_2T - ((t - r0) - w)
    r = r0 - w
    y = (r0 - r) - w
    z = r * r
    v = z * r
    ps = fma(fma(fma(_S6, z, _S5), z, _S4), z, _S3)
    ps = fma(ps, z, _S2)
    sin_r = r - ((z * (0.5 * y - v * ps) - y) - v * _S1)
    pc = fma(fma(fma(fma(fma(_C6, z, _C5), z, _C4), z, _C3), z, _C2), z, _C1) * z
    hz = 0.5 * z
    w = 1.0 - hz
    cos_r = w + (((1.0 - w) - hz) + (z * pc - r * y))
    q = k - 4.0 * math.floor(k * 0.25)
    odd = (q == 1.0) | (q == 3.0)
    s = (cos_r if odd else sin_r) * (-1.0 if q >= 2.0 else 1.0)
    c = (sin_r if odd else cos_r) * (-1.0 if (q == 1.0) | (q == 2.0) else 1.0)
    return s, c


@njit(**_OPTS)
def _atan01(t: float) -> float:
    """atan t for t in [0, 1]: atan c + atan((t - c) / (1 + t c)) with c in {0, 1/2, 1} the
    nearest, so the series argument is within 1/4."""
    if t <= 0.25:
        u, hi, lo = t, 0.0, 0.0
    elif t <= 0.75:
        u, hi, lo = (2.0 * t - 1.0) / (2.0 + t), _ATAN_HALF_HI, _ATAN_HALF_LO
    else:
        u, hi, lo = (t - 1.0) / (t + 1.0), _PIO4_HI, _PIO4_LO
    z = u * u
    p = fma(_A13, z, _A12)
    p = fma(p, z, _A11)
    p = fma(p, z, _A10)
    p = fma(p, z, _A9)
    p = fma(p, z, _A8)
    p = fma(p, z, _A7)
    p = fma(p, z, _A6)
    p = fma(p, z, _A5)
    p = fma(p, z, _A4)
    p = fma(p, z, _A3)
    p = fma(p, z, _A2)
    p = fma(p, z, _A1)
    return hi + (lo + fma(u * z, p, u))


@njit(**_OPTS)
def atan2(y: float, x: float) -> float:
    """The angle of (x, y) in [-pi, pi], C99's signs and special values."""
    if x != x or y != y:
        return x + y
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    if ax == ay:
        t = 0.0 if ax == 0.0 else 1.0  # also both infinite
    else:
        t = ax / ay if swap else ay / ax
    a = _atan01(t)
    if swap:
        a = _PIO2_HI + (_PIO2_LO - a)
    if math.copysign(1.0, x) < 0.0:
        a = _PI_HI + (_PI_LO - a)
    return -a if math.copysign(1.0, y) < 0.0 else a
