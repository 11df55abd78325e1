"""The compiled kernel is used only where it is bit-identical to numpy; elsewhere numpy runs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from offboard.model import kernel_support
from offboard.platform_info import fingerprint


def test_numpy_is_always_numpy() -> None:
    assert kernel_support.effective_backend("numpy") == "numpy"


def test_numba_falls_back_with_a_reason_where_the_kernel_is_not_exact(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    kernel_support.unsupported_reason.cache_clear()
    monkeypatch.setattr(kernel_support, "simd_features", lambda: ("sse4_2", "avx", "avx2"))
    try:
        reason = kernel_support.unsupported_reason()
        assert reason is not None and "AVX-512" in reason
        assert kernel_support.effective_backend("numba") == "numpy"
        assert fingerprint("numba")["backend"] == "numpy"
    finally:
        kernel_support.unsupported_reason.cache_clear()


def test_another_blas_core_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    kernel_support.unsupported_reason.cache_clear()
    monkeypatch.setattr(kernel_support, "simd_features", lambda: ("avx2", "avx512f"))
    monkeypatch.setattr(kernel_support, "blas_core", lambda: "OpenBLAS 0.3.27 Haswell")
    try:
        reason = kernel_support.unsupported_reason()
        assert reason is not None and "Haswell" in reason
    finally:
        kernel_support.unsupported_reason.cache_clear()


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

    want = kernel_support.keyed_cache_dir(os.environ.get("NUMBA_CACHE_DIR") or None)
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
