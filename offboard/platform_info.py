"""What the floating-point results of a flight depend on, and one BLAS thread per process.

``fingerprint(backend, controller)`` is the platform record run.json carries: the backend the
controller runs (and why not the one asked for), numpy and numba versions, the CPU numba
compiles for, the CPU's SIMD features, numpy's BLAS core and thread count. On the numba backend
the commands depend only on ``backend`` and ``numerics`` (the kernels' version): the same bits
on every CPU; on the numpy backend also on numpy, the machine, its SIMD and the BLAS.
``replay`` demands equality only where those match (``fingerprint_differences``).
``backend_fallback`` is the one line ``bench``, ``fly`` and ``demo`` print when the numpy
reference runs where the compiled kernels were asked for.

``pin_blas_threads()`` sets numpy's OpenBLAS to one thread (a second thread doubles the step
at M = 4000 on a 2-core machine, issue 13): the CLI sets the environment before numpy loads,
and every controller calls this at construction for processes started otherwise.
"""

from __future__ import annotations

import ctypes
import glob
import importlib.metadata
import importlib.util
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


def software_fma_note() -> str | None:
    """On an x86-64 CPU without FMA (before Haswell / Piledriver, some Atoms, a VM's qemu64
    model) the kernels' fused multiply-adds call glibc's software fma: the same numbers, 20-40
    times slower (docs/performance.md). A one-line hint then, else None."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return None
    simd = simd_features()
    if not simd or "fma" in simd:
        return None  # FMA present, or nothing known of the CPU
    return (
        "this CPU has no FMA: the kernels' fused multiply-adds run in software (the same "
        'numbers, 20-40x slower); backend = "numpy" is faster here'
    )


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


def numba_version() -> str | None:
    """The installed numba's version (from its metadata: numba is not imported), None when it
    cannot be imported (what ``kernel_support.unsupported_reason`` calls not installed)."""
    if importlib.util.find_spec("numba") is None:
        return None
    try:
        return importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:  # importable, but without its metadata
        numba = sys.modules.get("numba")
        return str(getattr(numba, "__version__", "unknown"))


@cache
def _host_cpu_name() -> str:
    import llvmlite.binding as llb

    return str(llb.get_host_cpu_name())


def numba_cpu() -> tuple[str | None, str | None]:
    """(CPU name, feature string) numba compiles for: ``numba.config.CPU_NAME`` and
    ``CPU_FEATURES`` once numba is imported (NUMBA_CPU_NAME / NUMBA_CPU_FEATURES before), the
    host's CPU (llvmlite's name for it) when no name is set; features None when not set (numba
    then takes the host's). (None, None) without numba."""
    if numba_version() is None:
        return None, None
    numba = sys.modules.get("numba")
    config = getattr(numba, "config", None)
    if config is not None:
        name, features = config.CPU_NAME, config.CPU_FEATURES
    else:
        name = os.environ.get("NUMBA_CPU_NAME") or None
        features = os.environ.get("NUMBA_CPU_FEATURES")
    if not name:
        try:
            name = _host_cpu_name()
        except Exception:  # an llvmlite that does not load: numba would not either
            name = None
    return name, (features or None)


def running_backend(backend: str, controller: str | None = None) -> str:
    """The backend a controller asked to run on ``backend`` runs (every controller's filter is
    a kernel, the pid's too): numpy where numba is not installed (``effective_backend``)."""
    from offboard.model.kernel_support import effective_backend

    del controller  # the same for every controller
    return effective_backend(backend)


def backend_fallback(backend: str, controller: str | None = None) -> str | None:
    """One line when the compiled kernels were asked for and the numpy reference runs instead
    (``kernel_support.unsupported_reason`` says why), else None."""
    if backend != "numba" or running_backend(backend, controller) == "numba":
        return None  # the kernels run, or none were asked for
    from offboard.model.kernel_support import unsupported_reason

    hint = "; pip install numba" if numba_version() is None else ""
    return f"{unsupported_reason()}: the numpy reference runs (slower){hint}"


def fingerprint(backend: str, controller: str | None = None) -> dict[str, Any]:
    """The platform record of run.json for a ``controller`` ("paper", "improved", "pid"; None:
    one with kernels) asked to run on ``backend`` ("numba" or "numpy"): the backend it runs
    (``running_backend``) and why not the one asked for (``backend_fallback``), versions, the
    CPU numba compiles for, the CPU's SIMD features, BLAS."""
    import numpy as np

    from offboard.model.kernel_support import NUMERICS

    cpu_name, cpu_features = numba_cpu()
    return {
        "backend": running_backend(backend, controller),
        "backend_fallback": backend_fallback(backend, controller),
        "numerics": NUMERICS,
        "numpy": np.__version__,
        "numba": numba_version(),
        "numba_cpu": cpu_name,
        "numba_cpu_features": cpu_features,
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
