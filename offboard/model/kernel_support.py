"""Whether the compiled kernel is bit-identical to the numpy reference on this machine.

The kernels (``offboard.model.kernel``, ``offboard.estimation.update_kernel``) reproduce
numpy's results by calling numpy's own AVX-512 exp and log (Intel SVML's ``__svml_exp8_ha``,
``__svml_log8_ha``) and by writing out the summation order of OpenBLAS 0.3.31's SkylakeX
kernels (gemm, gemv, ddot) and of numpy's pairwise sum. On another CPU or BLAS it would
either not run (no AVX-512: the exp would be an illegal instruction) or not match, so "numba"
falls back to the numpy reference there: the same numbers, only slower. This module decides,
without importing numba or the kernel.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import sys
from collections.abc import Sequence
from functools import cache
from pathlib import Path

from offboard.platform_info import blas_core, simd_features

DERIVED_BLAS = ("OpenBLAS 0.3.31", "SkylakeX")
"""The BLAS version (prefix) and core whose summation order the kernel writes out."""


@cache
def unsupported_reason() -> str | None:
    """None when the kernel runs bit-identical to numpy here, else why not (one line)."""
    if importlib.util.find_spec("numba") is None:
        return "numba is not installed"
    if "avx512f" not in simd_features():
        return "the CPU has no AVX-512, which the kernel's exp (numpy's own) needs"
    try:
        import numpy._core._multiarray_umath as umath

        lib = ctypes.CDLL(umath.__file__)
        for symbol in ("__svml_exp8_ha", "__svml_log8_ha"):
            if not hasattr(lib, symbol):
                return f"this numpy build does not export SVML's {symbol}"
    except (ImportError, OSError) as exc:
        return f"numpy's SVML exp cannot be loaded ({exc})"
    core = blas_core()
    version, name = DERIVED_BLAS
    if not (core.startswith(version) and core.endswith(name)):
        return f"numpy's BLAS is {core}; the kernel writes out {version} {name}'s sum order"
    return None


KERNEL_SOURCES_GLOB = "**/*kernel*.py"
"""The modules whose compiled functions call one another (offboard/**/)."""
FMA_SOURCE = Path(__file__).resolve().parent / "fma_kernel.py"
"""offboard.model.fma_kernel, which sitl_stub's kernel inlines too (its cache key's extra)."""


def keyed_cache_dir(
    user_dir: str | None, package: Path | None = None, extra: Sequence[Path] = ()
) -> str:
    """numba's cache directory for the kernels: a folder named after a hash of every kernel
    module's source (and of the extra files, modules of another package they inline), under
    user_dir (NUMBA_CACHE_DIR) or the package's ``__pycache__``.

    numba keys a cached function on its own file only, so a function in update_kernel.py that
    inlines kernel.step_into would otherwise load its old machine code after kernel.py changed.
    """
    package = package or Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for path in sorted(package.glob(KERNEL_SOURCES_GLOB)):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    for path in extra:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    base = Path(user_dir) if user_dir else package / "__pycache__"
    return str(base / f"numba-{digest.hexdigest()[:16]}")


def effective_backend(requested: str) -> str:
    """The backend a controller runs: "numba" only where it is bit-identical, else "numpy"."""
    return "numpy" if requested == "numba" and unsupported_reason() is not None else requested


SCIPY_BLAS = "scipy.linalg.cython_blas"
"""What numba imports, to know whether np.dot may call a BLAS, when its array maths loads."""


def import_numba_array_maths() -> None:
    """Import numba's array maths (``numba.np.arraymath``, which numba loads with the first
    kernel) without the scipy.linalg it imports to look for a BLAS: 0.1-0.3 s of a
    controller's start, for the ``np.correlate`` and ``np.convolve`` of compiled code only
    (they then sum in a plain loop), which no kernel here calls; np.dot and np.linalg in
    compiled code still import scipy when they are compiled. Nothing is skipped when scipy's
    BLAS or numba's array maths is loaded already."""
    if "numba.np.arraymath" in sys.modules or SCIPY_BLAS in sys.modules:
        return
    sys.modules[SCIPY_BLAS] = None  # type: ignore[assignment]  # import fails: ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if SCIPY_BLAS in sys.modules and sys.modules[SCIPY_BLAS] is None:
            del sys.modules[SCIPY_BLAS]
