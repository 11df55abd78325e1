"""Where the compiled kernels run and where numba caches them: the kernels define the numbers
on every CPU, so the one reason left to fall back to numpy is that numba is not installed
(decided without importing numba); the cache folder is keyed on every kernel source."""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from offboard.model import kernel_support
from offboard.platform_info import backend_fallback, fingerprint


def test_numpy_is_always_numpy() -> None:
    assert kernel_support.effective_backend("numpy") == "numpy"


def test_without_numba_the_numpy_reference_runs_and_says_why(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real_find_spec = importlib.util.find_spec

    def find_spec(name: str, package: str | None = None) -> importlib.machinery.ModuleSpec | None:
        return None if name == "numba" else real_find_spec(name, package)

    kernel_support.unsupported_reason.cache_clear()
    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    try:
        assert kernel_support.unsupported_reason() == "numba is not installed"
        assert kernel_support.effective_backend("numba") == "numpy"
        assert fingerprint("numba")["backend"] == "numpy"
        fallback = backend_fallback("numba")
        assert fallback is not None and fallback.startswith("numba is not installed")
    finally:
        kernel_support.unsupported_reason.cache_clear()


def test_with_numba_the_kernels_run_on_any_cpu() -> None:
    """No CPU, SIMD or BLAS gate: numba installed is enough, whatever the CPU numba compiles
    for (this file runs under NUMBA_CPU_NAME=generic too)."""
    pytest.importorskip("numba")
    kernel_support.unsupported_reason.cache_clear()
    try:
        assert kernel_support.unsupported_reason() is None
        assert kernel_support.effective_backend("numba") == "numba"
        assert backend_fallback("numba") is None
    finally:
        kernel_support.unsupported_reason.cache_clear()


def test_the_gate_does_not_import_numba() -> None:
    code = (
        "import sys\n"
        "from offboard.model import kernel_support\n"
        "kernel_support.unsupported_reason()\n"
        "kernel_support.effective_backend('numba')\n"
        "print('numba' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.strip() == "False"


def test_the_kernel_cache_is_keyed_on_every_kernel_source(tmp_path: Path) -> None:
    # numba keys a cached function on its own file: a caller in one kernel module would load
    # the old code of a callee whose module changed; the folder name changes with either file
    (tmp_path / "model").mkdir()
    (tmp_path / "estimation").mkdir()
    kernel = tmp_path / "model" / "kernel.py"
    caller = tmp_path / "estimation" / "update_kernel.py"
    other = tmp_path / "model" / "dynamics.py"
    for path in (kernel, caller, other):
        path.write_text("x = 1\n")
    first = kernel_support.keyed_cache_dir(None, tmp_path)
    assert first.startswith(str(tmp_path / "__pycache__" / "numba-"))
    assert kernel_support.keyed_cache_dir(None, tmp_path) == first  # stable
    other.write_text("x = 2\n")  # not a kernel module: no recompile
    assert kernel_support.keyed_cache_dir(None, tmp_path) == first
    kernel.write_text("x = 2\n")
    second = kernel_support.keyed_cache_dir(None, tmp_path)
    assert second != first
    caller.write_text("x = 2\n")
    assert kernel_support.keyed_cache_dir(None, tmp_path) not in (first, second)
    mine = kernel_support.keyed_cache_dir(str(tmp_path / "mine"), tmp_path)  # NUMBA_CACHE_DIR
    assert mine.startswith(str(tmp_path / "mine" / "numba-"))


def test_the_loaded_kernel_caches_in_the_keyed_folder() -> None:
    pytest.importorskip("numba")
    reason = kernel_support.unsupported_reason()
    if reason is not None:
        pytest.skip(reason)
    import numba

    from offboard.model import kernel  # noqa: F401

    want = kernel_support.offboard_cache_dir(os.environ.get("NUMBA_CACHE_DIR") or None)
    assert numba.config.CACHE_DIR == want  # type: ignore[attr-defined]
    assert any(Path(want).rglob("kernel.*.nbi"))  # the kernel's index files are there


def test_the_cache_key_covers_the_extra_files(tmp_path: Path) -> None:
    """A kernel that inlines another package's module (the stub's, offboard's fma) names it as
    an extra: editing it changes the folder too."""
    (tmp_path / "a_kernel.py").write_text("x = 1\n")
    shared = tmp_path / "shared.py"
    shared.write_text("y = 1\n")
    first = kernel_support.keyed_cache_dir(None, tmp_path, extra=(shared,))
    assert first != kernel_support.keyed_cache_dir(None, tmp_path)
    shared.write_text("y = 2\n")
    assert kernel_support.keyed_cache_dir(None, tmp_path, extra=(shared,)) != first
