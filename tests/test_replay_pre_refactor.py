"""Flights recorded by an earlier version of the numbers replay as flights of another platform.

tests/fixtures/pre_refactor/{improved,pid}/ hold the offboard.tlog, run.json and config.toml of
``offboard demo --seed 3 --duration 6 --controller ...`` flown before the architecture refactor
(issue 15), with the numbers of that time: numpy's on one AVX-512 CPU (issue 23 replaced them
by the kernels' own, ``kernel_support.NUMERICS``). Their run.json has no platform record, so
replay cannot expect equality: it recomputes every command, reports how far they deviate and
exits 0 (the old-version path). tests/test_replay_across_cpus.py holds the flights that must
replay exactly.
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
    assert any(d.startswith("numerics None -> ") for d in summary["platform_differences"])
    # Another version's numbers: the commands deviate, but they are the same controller's.
    assert summary["commands_matched"] < 599
    assert summary["first_mismatch"] is not None


@pytest.mark.parametrize("controller", ["improved", "pid"])
def test_old_version_replay_says_why_the_commands_differ(
    controller: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["replay", str(FIXTURES / controller / "offboard.tlog"), "--out",
                 str(tmp_path / "out")])  # fmt: skip
    err = capsys.readouterr()
    assert code == 0
    note = next(line for line in (err.out + err.err).splitlines() if line.startswith("note:"))
    assert "recorded on another platform" in note
    assert "numerics None -> " in note


@pytest.mark.parametrize("controller", ["improved", "pid"])
def test_replayed_flight_has_the_recorded_summary_figures(controller: str, tmp_path: Path) -> None:
    """The same FlightSummary rule over the replayed samples gives what fly wrote in run.json
    (the figures of the telemetry; max_thrust is of the recomputed commands, which deviate)."""
    out = tmp_path / "summary.json"
    main(["replay", str(FIXTURES / controller / "offboard.tlog"), "--out", str(tmp_path / "o"),
          "--json", str(out), "--quiet"])  # fmt: skip
    flight = json.loads(out.read_text())["flight"]
    recorded = json.loads((FIXTURES / controller / "run.json").read_text())["summary"]
    for key in ("reached", "time_to_target_s", "final_distance_m", "steps", "nan_commands"):
        assert flight[key] == recorded[key], key
    assert flight["max_thrust"] == pytest.approx(recorded["max_thrust"], abs=0.1)
