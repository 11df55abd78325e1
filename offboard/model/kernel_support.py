"""Whether the compiled kernels run here, and where numba caches them.

The kernels (``offboard.model.kernel``, ``offboard.estimation.update_kernel``,
``offboard.control.pf_mpc_kernel``, ``offboard.model.pcg64_kernel``) define the numbers of the
numba backend on every CPU numba compiles for (``offboard.model.fma_kernel`` says why), so
the one reason left not to run them is that numba is not installed: then "numba" falls back
to the numpy reference (the same equations, numbers within the tolerance of
tests/test_core_kernel.py, slower). This module decides without importing numba.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from collections.abc import Sequence
from functools import cache
from pathlib import Path

NO_NUMBA = "numba is not installed"
NUMERICS = "fma-1"
"""The version of the numba backend's numbers (run.json's platform "numerics"): a change of
the kernels that changes any bit of a flight bumps it, and replay then expects deviations
instead of equality for flights recorded before (tests/fixtures/kernel_hashes.json pins it)."""


@cache
def unsupported_reason() -> str | None:
    """None when the compiled kernels run here, else why not (one line)."""
    if importlib.util.find_spec("numba") is None:
        return NO_NUMBA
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
    """The backend a controller runs: "numba" where numba is installed, else "numpy"."""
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
