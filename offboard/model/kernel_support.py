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
NUMERICS = "fma-2"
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
TRIG_SOURCE = Path(__file__).resolve().parent / "rotations.py"
"""offboard.model.rotations, whose sin/cos constants fma_kernel compiles in (not a kernel
module: every cache key that covers fma_kernel names it as an extra)."""
FMA_SOURCES = (Path(__file__).resolve().parent / "fma_kernel.py", TRIG_SOURCE)
"""offboard.model.fma_kernel and what it compiles in, which sitl_stub's kernel inlines too
(its cache key's extra)."""


def offboard_cache_dir(user_dir: str | None) -> str:
    """numba's cache folder of offboard's kernels (``keyed_cache_dir`` of this package, with
    the sin/cos constants they compile in)."""
    return keyed_cache_dir(user_dir, extra=(TRIG_SOURCE,))


CACHE_FOLDER_NAME = r"numba-[0-9a-f]{16}"
"""The keyed folders' names (``keyed_cache_dir``): the only ones it ever removes."""
CACHE_SOURCE_MARK = "offboard-source.txt"
"""In each keyed folder: the package folder whose sources it was compiled from."""


def keyed_cache_dir(
    user_dir: str | None, package: Path | None = None, extra: Sequence[Path] = ()
) -> str:
    """numba's cache directory for the kernels: a folder named after a hash of every kernel
    module's source (and of the extra files, modules of another package they inline), under
    the first of these that can be written: user_dir (NUMBA_CACHE_DIR) when given, the
    package's ``__pycache__``, the user's cache folder (``$XDG_CACHE_HOME/offboard`` or
    ``~/.cache/offboard``: a wheel installed system-wide, a read-only container layer), a
    private folder of the temporary directory (``offboard-<uid>``). When none can, the first,
    and numba falls back to its own folders (they are not keyed: a last resort).

    numba keys a cached function on its own file only, so a function in update_kernel.py that
    inlines kernel.step_into would otherwise load its old machine code after kernel.py changed.
    The folder is created here; when it is new, the folders of earlier sources beside it are
    removed (``numba-<16 hex>`` only): in the package's own ``__pycache__`` all of them, in a
    shared folder only those compiled from this package folder or from one that is gone
    (their CACHE_SOURCE_MARK says which), not another checkout's or the other package's.
    """
    package = package or Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for path in sorted(package.glob(KERNEL_SOURCES_GLOB)):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    for path in extra:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    name = f"numba-{digest.hexdigest()[:16]}"
    own = package / "__pycache__"
    first = Path(user_dir) if user_dir else own
    for base_of in (lambda: first, lambda: own, _user_cache_base, _private_temp_base):
        base = base_of()
        if base is not None and _writable_folder(base / name, package, prune_all=base == own):
            return str(base / name)
    return str(first / name)


def _user_cache_base() -> Path | None:
    """$XDG_CACHE_HOME/offboard (an absolute XDG_CACHE_HOME only, as the XDG spec says) or
    ~/.cache/offboard; None without a home."""
    import os

    xdg = os.environ.get("XDG_CACHE_HOME", "")
    if os.path.isabs(xdg):
        return Path(xdg) / "offboard"
    try:
        return Path.home() / ".cache" / "offboard"
    except (RuntimeError, KeyError):  # no HOME and no passwd entry
        return None


def _private_temp_base() -> Path | None:
    """``offboard-<uid>`` in the temporary directory, when it is ours alone (created 0700, or
    found owned by us with no group or other access): numba's cache files are loaded as code."""
    import os
    import stat
    import tempfile

    getuid = getattr(os, "getuid", None)
    if getuid is None:
        return None
    try:
        base = Path(tempfile.gettempdir()) / f"offboard-{getuid()}"
        base.mkdir(mode=0o700, exist_ok=True)
        st = base.lstat()
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != getuid() or st.st_mode & 0o077:
        return None
    return base


def _writable_folder(folder: Path, package: Path, prune_all: bool) -> bool:
    """Create folder (when new, remove its stale siblings), check that a file can be written in
    it, as numba does before it uses a cache folder, and mark its source."""
    import tempfile

    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        try:
            folder.mkdir()
            new = True
        except FileExistsError:
            new = False
        tempfile.TemporaryFile(dir=folder).close()
        mark = folder / CACHE_SOURCE_MARK
        if new or not mark.exists():  # (a folder of an offboard before the marks)
            mark.write_text(f"{package}\n", encoding="utf-8")
    except OSError:
        return False
    if new:
        _prune_stale_siblings(folder, package, prune_all)
    return True


def _prune_stale_siblings(folder: Path, package: Path, prune_all: bool) -> None:
    """Remove the ``numba-<16 hex>`` folders beside folder that were compiled from earlier
    sources: all of them when prune_all (the package's own ``__pycache__``), else those whose
    CACHE_SOURCE_MARK names this package folder or one that no longer exists. Best effort: a
    folder that cannot be removed stays, a process still loading from one recompiles."""
    import re
    import shutil

    try:
        siblings = list(folder.parent.iterdir())
    except OSError:
        return
    for other in siblings:
        if other.name == folder.name or not re.fullmatch(CACHE_FOLDER_NAME, other.name):
            continue
        if other.is_symlink() or not other.is_dir():
            continue
        if not prune_all:
            try:
                source = (other / CACHE_SOURCE_MARK).read_text(encoding="utf-8").strip()
            except (OSError, UnicodeDecodeError):
                continue  # not known to be ours: another checkout's, an older offboard's
            if source != str(package) and (not source or Path(source).exists()):
                continue
        shutil.rmtree(other, ignore_errors=True)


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
