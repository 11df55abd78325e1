# mypy: disable-error-code="call-overload, call-arg, var-annotated, misc, no-untyped-def"
"""exp, log, sin, cos, tan and atan2 of one Python float, the same bits on every CPU: the
compiled ``offboard.model.fma_kernel`` functions, for the scalar arithmetic of the
controller that runs in Python (the PID law, the latency estimator, the reference's frame).

Python's own float arithmetic (+, -, *, /, math.sqrt) is IEEE's and needs nothing here; libm's
transcendental functions (``math.exp``, ``math.sin``...) differ between the variants glibc
picks per CPU. Without numba these are ``math``'s (the numpy backend's numbers).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from offboard.model.kernel_support import unsupported_reason

Unary = Callable[[float], float]

exp: Unary
log: Unary
sin: Unary
cos: Unary
tan: Unary
atan2: Callable[[float, float], float]

if unsupported_reason() is None:
    from numba import njit

    from offboard.model import fma_kernel as _fk
    from offboard.model.kernel import _OPTS  # also keys numba's cache on every kernel source

    @njit("float64(float64)", **_OPTS)
    def exp(x: float) -> float:
        return _fk.exp(x)

    @njit("float64(float64)", **_OPTS)
    def log(x: float) -> float:
        return _fk.log(x)

    @njit("float64(float64)", **_OPTS)
    def sin(x: float) -> float:
        return _fk.sincos(x)[0]

    @njit("float64(float64)", **_OPTS)
    def cos(x: float) -> float:
        return _fk.sincos(x)[1]

    @njit("float64(float64)", **_OPTS)
    def tan(x: float) -> float:
        s, c = _fk.sincos(x)
        return s / c

    @njit("float64(float64, float64)", **_OPTS)
    def atan2(y: float, x: float) -> float:
        return _fk.atan2(y, x)

else:
    exp, log, sin, cos, tan, atan2 = math.exp, math.log, math.sin, math.cos, math.tan, math.atan2


def expm1(x: float) -> float:
    """exp(x) - 1 without the cancellation near 0 (Kahan's: (u - 1) x / log u, u = exp(x)),
    within a few ulp, from this module's exp and log."""
    u = exp(x)
    if u == 1.0:
        return x
    um1 = u - 1.0
    if um1 == -1.0 or not math.isfinite(u):
        return um1
    return um1 * x / log(u)


def hypot(a: float, b: float) -> float:
    """sqrt(a^2 + b^2) in that order (math.hypot is libm's; these sizes cannot overflow)."""
    return math.sqrt(a * a + b * b)
