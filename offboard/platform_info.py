"""What the floating-point results of a flight depend on, and one BLAS thread per process.

``fingerprint(backend)`` is the platform record run.json carries: numpy and numba versions, the
CPU's SIMD features, numpy's BLAS core and thread count. Two machines with the same fingerprint
give bit-identical commands for the same flight; ``replay`` demands equality only then.

``pin_blas_threads()`` sets numpy's OpenBLAS to one thread (a second thread doubles the step
at M = 4000 on a 2-core machine, issue 13): the CLI sets the environment before numpy loads,
and every controller calls this at construction for processes started otherwise.
"""

from __future__ import annotations

import ctypes
import glob
import os
import platform
import sys
from functools import cache
from pathlib import Path
from typing import Any

BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
# The SIMD features that change which code numpy, SVML and OpenBLAS run.
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512vl", "avx512bw")


def pin_blas_environment() -> None:
    """Ask for one BLAS thread through the environment (effective before numpy is imported)."""
    for name in BLAS_ENV:
        os.environ.setdefault(name, "1")


@cache
def _openblas() -> tuple[ctypes.CDLL, str] | None:
    """numpy's bundled OpenBLAS and its symbol suffix, or None (another BLAS)."""
    import numpy as np

    libs = Path(np.__file__).resolve().parent.parent / "numpy.libs"
    for path in sorted(glob.glob(str(libs / "libscipy_openblas*.so*"))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("64_", ""):
            if hasattr(lib, f"scipy_openblas_set_num_threads{suffix}"):
                return lib, suffix
    return None


def pin_blas_threads() -> int | None:
    """Set numpy's OpenBLAS to one thread; returns its thread count after, None if unknown."""
    found = _openblas()
    if found is None:
        return None
    lib, sfx = found
    getattr(lib, f"scipy_openblas_set_num_threads{sfx}")(ctypes.c_int(1))
    return blas_threads()


def blas_threads() -> int | None:
    """numpy's OpenBLAS thread count now, None if unknown."""
    found = _openblas()
    if found is None:
        return None
    lib, sfx = found
    fn = getattr(lib, f"scipy_openblas_get_num_threads{sfx}")
    fn.restype = ctypes.c_int
    return int(fn())


def blas_core() -> str:
    """numpy's BLAS and the kernel core it picked for this CPU, e.g. 'OpenBLAS SapphireRapids'."""
    found = _openblas()
    if found is None:
        try:
            import numpy as np

            cfg: Any = np.show_config(mode="dicts")
            return str(cfg["Build Dependencies"]["blas"]["name"])
        except Exception:  # a best-effort label
            return "unknown"
    lib, sfx = found
    core = getattr(lib, f"scipy_openblas_get_corename{sfx}")
    core.restype = ctypes.c_char_p
    conf = getattr(lib, f"scipy_openblas_get_config{sfx}")
    conf.restype = ctypes.c_char_p
    version = conf().decode(errors="replace").split()[:2]
    return f"{' '.join(version)} {core().decode(errors='replace')}"


@cache
def simd_features() -> tuple[str, ...]:
    """The SIMD_FLAGS this CPU has (/proc/cpuinfo; numpy's runtime detection elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
        for line in text.splitlines():
            if line.startswith("flags"):
                have = set(line.split(":", 1)[1].split())
                return tuple(f for f in SIMD_FLAGS if f in have)
    except OSError:
        pass
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats

        return tuple(f for f in SIMD_FLAGS if feats.get(f.upper().replace("_", ""), False))
    except ImportError:
        return ()


def fingerprint(backend: str) -> dict[str, Any]:
    """The platform record of run.json for a controller asked to run on ``backend`` ("numba" or
    "numpy"): the backend it runs (numpy where the kernel is not bit-exact), versions, CPU, BLAS."""
    import numpy as np

    from offboard.model.kernel_support import effective_backend

    backend = effective_backend(backend)

    numba_version = None
    if backend == "numba" or "numba" in sys.modules:
        import numba

        numba_version = numba.__version__
    from offboard.model.kernel_support import NUMERICS

    return {
        "backend": backend,
        "numerics": NUMERICS,
        "numpy": np.__version__,
        "numba": numba_version,
        "machine": platform.machine(),
        "simd": list(simd_features()),
        "blas": blas_core(),
        "blas_threads": blas_threads(),
    }


def fingerprint_differences(recorded: dict[str, Any], here: dict[str, Any]) -> list[str]:
    """Why results may differ: 'numpy 2.4.6 -> 2.3.0' per field that changed (threads aside).

    On the numba backend the numbers are the kernels' (``kernel_support.NUMERICS``), the same
    on every CPU, BLAS and numpy build: only the backend and that version count. A record from
    before the version existed (no "numerics") differs by it. On numpy the numbers are numpy's
    and the BLAS's on this CPU: their versions, the machine and its SIMD count."""
    keys: tuple[str, ...] = ("backend", "numerics")
    if recorded.get("backend") == "numpy" and here.get("backend") == "numpy":
        keys = ("numpy", "machine", "simd", "blas")
    return [
        f"{k} {recorded.get(k)} -> {here.get(k)}" for k in keys if recorded.get(k) != here.get(k)
    ]
