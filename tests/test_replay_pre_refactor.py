"""Flights recorded before the architecture refactor (issue 15) still replay exactly.

tests/fixtures/pre_refactor/{improved,pid}/ hold the offboard.tlog, run.json and config.toml of
``offboard demo --seed 3 --duration 6 --controller ...`` flown with the code as it stood before
the refactor. Replaying them with today's code must reproduce every recorded command.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from offboard.cli import main

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "pre_refactor"


@pytest.mark.parametrize("controller", ["improved", "pid"])
def test_pre_refactor_flight_replays_every_command(controller: str, tmp_path: Path) -> None:
    out = tmp_path / "summary.json"
    code = main(
        [
            "replay",
            str(FIXTURES / controller / "offboard.tlog"),
            "--out",
            str(tmp_path / "out"),
            "--json",
            str(out),
            "--quiet",
        ]
    )
    summary = json.loads(out.read_text())
    assert code == 0
    assert summary["controller"] == controller
    assert summary["commands_compared"] == 599
    assert summary["commands_matched"] == 599
    assert summary["first_mismatch"] is None


@pytest.mark.parametrize("controller", ["improved", "pid"])
def test_replayed_flight_has_the_recorded_summary_figures(controller: str, tmp_path: Path) -> None:
    """The same FlightSummary rule over the replayed samples gives what fly wrote in run.json."""
    out = tmp_path / "summary.json"
    main(["replay", str(FIXTURES / controller / "offboard.tlog"), "--out", str(tmp_path / "o"),
          "--json", str(out), "--quiet"])  # fmt: skip
    flight = json.loads(out.read_text())["flight"]
    recorded = json.loads((FIXTURES / controller / "run.json").read_text())["summary"]
    for key in ("reached", "time_to_target_s", "final_distance_m", "steps", "nan_commands"):
        assert flight[key] == recorded[key], key
    assert flight["max_thrust"] == pytest.approx(recorded["max_thrust"], abs=1e-6)
