"""``offboard replay`` on real logs recorded by other systems (../shared/fixtures/tlogs)."""

from __future__ import annotations

import csv
import itertools
import json
import sys
from pathlib import Path

import pytest

from offboard.cli import main

FIXTURES = Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "tlogs"
ARDUCOPTER = FIXTURES / "arducopter-flight-2015.tlog"
ARDUSUB = FIXTURES / "ardusub-no-local-position.tlog"


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(
            f"real-log fixture {path.name} not present (expected in {FIXTURES}; a "
            "clone without ../shared has none)"
        )
    return path


def run_json(tmp_path: Path, *args: str) -> tuple[int, dict]:
    js = tmp_path / "r.json"
    code = main(["replay", *args, "--json", str(js), "--out", str(tmp_path / "out")])
    return code, json.loads(js.read_text())


def test_arducopter_summary_only(tmp_path, capsys):
    code, r = run_json(tmp_path, str(need(ARDUCOPTER)), "--summary-only")
    assert code == 0
    assert r["messages"] == 76_791 and r["bad_data"] == 1_314
    assert r["by_type"]["LOCAL_POSITION_NED"] == 1_161 and r["by_type"]["HEARTBEAT"] == 2_421
    assert r["by_type"]["ATTITUDE"] == 2_829 and r["position_samples"] == 1_161
    assert r["span_s"] == pytest.approx(1377, abs=1)
    assert r["scan"]["mavlink_versions"] == {"1": 76_791}
    assert r["scan"]["rates_hz"]["LOCAL_POSITION_NED"] == pytest.approx(0.84, abs=0.02)
    assert r["scan"]["position_gaps"][0]["gap_s"] > 60
    assert r["rows_written"] == 0 and r["first_mismatch"] is None
    assert any("bad CRC" in w for w in r["warnings"])
    out = capsys.readouterr().out
    assert "messages/s" in out
    # a figure, not a timed assertion
    sys.stderr.write(f"\n[arducopter --summary-only: {r['messages_per_s']:.0f} messages/s]\n")


def test_arducopter_full_replay_steps_the_controller_on_every_sample(tmp_path):
    code, r = run_json(tmp_path, str(need(ARDUCOPTER)), "--seed", "1")
    assert code == 0
    assert r["system_id"] == 1 and r["autopilot"] == "ArduPilot" and r["own_log"] is False
    # 1,161 stamps, of which 6 follow a gap longer than the clock jump bound (5 s, as the
    # filter's max_gap_s): each is the candidate of a jump, the next sample confirms it
    # (issue 12), so 1,155 samples
    assert r["position_samples"] == 1_155 and r["rows_written"] == 1_155
    assert r["controller_steps"] == 1_155 and r["nan_commands"] == 0
    assert r["controller_errors"] == 0
    assert r["filter_resets"] >= 1  # gaps of more than max_gap_s = 5 s
    assert r["commands_compared"] == 0
    with open(tmp_path / "out" / "replay.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1_155
    t = [float(x["t_s"]) for x in rows]
    assert all(b > a for a, b in itertools.pairwise(t))
    for x in rows:
        assert 0.0 <= float(x["thrust"]) <= 1.0 and x["est_n_m"] != ""
    sys.stderr.write(
        f"\n[arducopter replay: {r['controller_steps']} steps, step p50 "
        f"{r['controller_step_ms']['p50']:.1f} ms]\n"
    )


def test_ardusub_without_local_position(tmp_path, capsys):
    path = str(need(ARDUSUB))
    code = main(["replay", path, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "no LOCAL_POSITION_NED" in err[0] and "ATTITUDE 36" in err[0]
    assert "HEARTBEAT 46" in err[0]
    code, r = run_json(tmp_path, path, "--summary-only")
    assert code == 0 and r["messages"] == 1_426 and r["position_samples"] == 0
    assert r["scan"]["mavlink_versions"] == {"2": 1_426}
    assert r["span_s"] == pytest.approx(11.5, abs=0.1)
