"""Flights recorded on one CPU target replay exactly on another (issue 23, item 4a).

tests/fixtures/generic_target/{improved,paper,pid}/ hold the offboard.tlog, run.json and
config.toml of ``offboard demo --quiet --seed 3 --duration 6 --controller ...`` recorded with
the kernels compiled for numba's lowest x86-64 target and the numpy/BLAS of another machine:

    NUMBA_CPU_NAME=generic OPENBLAS_CORETYPE=Nehalem \
    NPY_DISABLE_CPU_FEATURES="X86_V3 X86_V4 AVX512_ICL AVX512_SPR"

The suite replays them under the host's best target (the README's ``pytest``) and, in
``.ci/run``'s second pass, under the lowest one again with glibc's FMA and AVX2 variants off
(``GLIBC_TUNABLES``): every recomputed command must equal the recorded one, bit for bit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from offboard.cli import main

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "generic_target"


@pytest.mark.parametrize("controller", ["improved", "paper", "pid"])
def test_flight_recorded_under_the_lowest_target_replays_every_command(
    controller: str, tmp_path: Path
) -> None:
    out = tmp_path / "summary.json"
    code = main(["replay", str(FIXTURES / controller / "offboard.tlog"), "--out",
                 str(tmp_path / "out"), "--json", str(out), "--quiet"])  # fmt: skip
    summary = json.loads(out.read_text())
    assert code == 0
    assert summary["controller"] == controller
    assert summary["platform_differences"] == []
    assert summary["commands_compared"] == 599
    assert summary["commands_matched"] == 599
    assert summary["first_mismatch"] is None


@pytest.mark.parametrize("controller", ["improved", "pid"])
def test_replayed_flight_has_the_recorded_summary_figures(controller: str, tmp_path: Path) -> None:
    """The FlightSummary of the replay is what fly wrote in run.json, max_thrust (of the
    recomputed commands) included."""
    out = tmp_path / "summary.json"
    main(["replay", str(FIXTURES / controller / "offboard.tlog"), "--out", str(tmp_path / "o"),
          "--json", str(out), "--quiet"])  # fmt: skip
    flight = json.loads(out.read_text())["flight"]
    recorded = json.loads((FIXTURES / controller / "run.json").read_text())["summary"]
    for key in ("reached", "time_to_target_s", "final_distance_m", "steps", "nan_commands"):
        assert flight[key] == recorded[key], key
    assert flight["max_thrust"] == pytest.approx(recorded["max_thrust"], abs=1e-6)


def test_the_fixtures_were_recorded_by_the_numba_backend_of_these_numerics() -> None:
    from offboard.model.kernel_support import NUMERICS

    for controller in ("improved", "paper", "pid"):
        run = json.loads((FIXTURES / controller / "run.json").read_text())
        assert run["platform"]["backend"] == "numba"
        assert run["platform"]["numerics"] == NUMERICS
        assert run["platform"]["blas"].endswith("Nehalem")  # not this machine's BLAS kernel
