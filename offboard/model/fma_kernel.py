"""``fma(a, b, c)`` for compiled code: a * b + c rounded once (LLVM's ``llvm.fma.f64``, what
OpenBLAS's FMA instructions compute), for the kernels that write out OpenBLAS's sum orders in
both packages (``offboard.model.kernel``, ``sitl_stub.physics_kernel``). Importing it compiles
nothing; both kernels' cache keys include this file (``kernel_support.keyed_cache_dir``).
"""

from __future__ import annotations

from typing import Any

from llvmlite import ir as _ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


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
