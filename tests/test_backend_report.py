"""The backend a run used, reported truthfully (issue 23, item 2): ``bench --json``, run.json's
platform record and the one line of bench, fly and demo name the backend the controller ran,
numba's version and the CPU numba compiles for; the one reason given for the numpy reference
is ``kernel_support.unsupported_reason()``'s.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from cli_helpers import offboard

from offboard.config import Config, with_overrides
from offboard.flight.provenance import RunRecord
from offboard.model import kernel_support
from offboard.platform_info import backend_fallback, fingerprint

NOT_INSTALLED = "numba is not installed: the numpy reference runs (slower); pip install numba"


@pytest.fixture
def no_numba(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """numba cannot be imported here (``sys.modules["numba"] = None``: find_spec finds none),
    and unsupported_reason decides again."""
    kernel_support.unsupported_reason.cache_clear()
    monkeypatch.setitem(sys.modules, "numba", None)
    yield
    kernel_support.unsupported_reason.cache_clear()


def _expected_numba_cpu() -> str:
    numba = pytest.importorskip("numba")
    import llvmlite.binding as llb

    return numba.config.CPU_NAME or llb.get_host_cpu_name()  # type: ignore[attr-defined]


def test_bench_json_names_the_backend_it_ran_everywhere(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "b.json"
    r = offboard(capsys, "bench", "--quick", "--particles", "20", "--controller", "improved",
                 "--json", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    fp = doc["machine"]["fingerprint"]
    ran = kernel_support.effective_backend("numba")
    assert doc["backend"] == doc["by_controller"]["improved"]["20"]["backend"] == fp["backend"]
    assert doc["backend"] == ran  # the default backend is numba: what it falls back to
    numba = pytest.importorskip("numba")
    assert fp["numba"] == numba.__version__  # installed, whichever backend ran
    assert fp["numba_cpu"] == _expected_numba_cpu()
    reason = kernel_support.unsupported_reason()
    if ran == "numba":
        assert doc["backend_fallback"] is None and fp["backend_fallback"] is None
        assert "warning" not in r.stderr
    else:
        assert reason is not None and doc["backend_fallback"] == fp["backend_fallback"]
        assert doc["backend_fallback"].startswith(f"{reason}: the numpy reference runs")
        warnings = [line for line in r.stderr.splitlines() if "warning:" in line]
        assert warnings == [f"offboard bench: warning: {doc['backend_fallback']}"], r.stderr


def test_bench_without_numba_says_so_in_one_line(
    no_numba: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "b.json"
    r = offboard(capsys, "bench", "--quick", "--particles", "20", "--json", str(out))
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines() == [f"offboard bench: warning: {NOT_INSTALLED}"]
    doc = json.loads(out.read_text())
    assert doc["backend"] == "numpy" and doc["backend_fallback"] == NOT_INSTALLED
    for rows in doc["by_controller"].values():
        assert {fig["backend"] for fig in rows.values()} == {"numpy"}
    fp = doc["machine"]["fingerprint"]
    assert fp["backend"] == "numpy" and fp["backend_fallback"] == NOT_INSTALLED
    assert fp["numba"] is None and fp["numba_cpu"] is None


def test_the_pid_runs_the_kernels_filter_and_falls_back_from_nothing() -> None:
    fp = fingerprint("numba", "pid")
    assert fp["backend"] == "numba" and fp["backend_fallback"] is None
    assert backend_fallback("numpy", "improved") is None  # numpy asked for, numpy run


def test_run_json_records_the_backend_run_and_why(no_numba: None) -> None:
    cfg = with_overrides(Config(), controller="paper")
    platform = RunRecord(1, (1.0, 2.0, -3.0), cfg, 255, 190).to_json()["platform"]
    assert platform["backend"] == "numpy" and platform["backend_fallback"] == NOT_INSTALLED
    assert platform["numba"] is None


def test_the_numba_cpu_is_what_numba_is_told(monkeypatch: pytest.MonkeyPatch) -> None:
    """Before numba is imported, NUMBA_CPU_NAME / NUMBA_CPU_FEATURES (what numba.config reads)."""
    pytest.importorskip("numba")  # imported (its config), before it is hidden
    import llvmlite.binding as llb

    host = llb.get_host_cpu_name()  # what numba compiles for with neither variable set
    monkeypatch.delitem(sys.modules, "numba")  # not imported yet, as far as fingerprint sees
    monkeypatch.setenv("NUMBA_CPU_NAME", "generic")
    monkeypatch.setenv("NUMBA_CPU_FEATURES", "+sse4.2")
    fp = fingerprint("numba", "improved")
    assert fp["numba_cpu"] == "generic" and fp["numba_cpu_features"] == "+sse4.2"
    monkeypatch.delenv("NUMBA_CPU_NAME")
    monkeypatch.delenv("NUMBA_CPU_FEATURES")
    fp = fingerprint("numba", "improved")
    assert fp["numba_cpu"] == host and fp["numba_cpu_features"] is None


def test_the_demo_without_numba_says_so_in_one_line_and_in_run_json(
    no_numba: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "demo"
    r = offboard(capsys, "demo", "--duration", "0.5", "--log", str(log))
    assert r.returncode == 0, r.stderr
    said = [line for line in r.stderr.splitlines() if "numba" in line]
    assert said == [f"offboard demo: warning: {NOT_INSTALLED}"], r.stderr
    platform = json.loads((log / "run.json").read_text())["platform"]
    assert platform["backend"] == "numpy" and platform["backend_fallback"] == NOT_INSTALLED
    assert platform["numba"] is None and platform["numba_cpu"] is None


@pytest.mark.parametrize(
    ("machine", "simd", "noted"),
    [
        ("x86_64", ("sse4_2", "avx"), True),  # Sandy Bridge, qemu64: no FMA
        ("x86_64", ("sse4_2", "avx", "avx2", "fma"), False),
        ("x86_64", (), False),  # nothing known of the CPU: no guess
        ("aarch64", (), False),  # FMA is part of the architecture
    ],
)
def test_a_cpu_without_fma_is_named_in_the_too_slow_refusal(
    monkeypatch: pytest.MonkeyPatch, machine: str, simd: tuple[str, ...], noted: bool
) -> None:
    """Without FMA the kernels' fma runs in glibc's software (20-40x slower: docs/performance.md):
    the real-time refusal says so and names the faster backend, once, on its one line."""
    import types

    from offboard import fly, platform_info

    monkeypatch.setattr(platform_info.platform, "machine", lambda: machine)
    monkeypatch.setattr(platform_info, "simd_features", lambda: simd)
    rec = types.SimpleNamespace(warmup_step_ms={"p50": 30.0, "p99": 41.0, "cpu_p99": 40.0},
                                warmup_steps=5)  # fmt: skip
    text = fly._too_slow_text(rec, 0.01, kernels=True)  # type: ignore[arg-type]
    assert "\n" not in text and "more than the control period 10.0 ms" in text
    assert ("no FMA" in text and 'backend = "numpy"' in text) is noted
    assert "no FMA" not in fly._too_slow_text(rec, 0.01, kernels=False)  # type: ignore[arg-type]
