"""The compiled kernel is used only where it is bit-identical to numpy; elsewhere numpy runs."""

from __future__ import annotations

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
