"""Run folders (issue 16 item 5): kept only for flights that exchanged data; ``offboard runs``
lists the last ones from their run.json, an unreadable one as unreadable."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.cli import main
from offboard.cli.runs import exchanged_data, list_runs, read_entry, remove_run_folder
from offboard.demo import free_udp_port

PY = sys.executable


def _run_json(folder: Path, started: str, **extra: object) -> None:
    folder.mkdir(parents=True)
    run = {"program": "offboard fly", "started_utc": started, **extra}
    (folder / "run.json").write_text(json.dumps(run), encoding="utf-8")


def test_a_connection_that_heard_nobody_leaves_no_run_folder(tmp_path):
    port = free_udp_port()
    p = subprocess.run(
        [PY, "-m", "offboard", "fly", "--target", "1,0,-2", "--connect",
         f"udpin:127.0.0.1:{port}", "--connect-timeout", "0.5"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
    )  # fmt: skip
    assert p.returncode == 3, p.stderr
    assert "no heartbeat" in p.stderr and "Traceback" not in p.stderr
    assert "removed" in p.stdout
    runs = tmp_path / "runs"
    assert not runs.exists() or list(runs.iterdir()) == []


def test_a_given_log_folder_is_kept_even_without_a_vehicle(tmp_path):
    log = tmp_path / "mine"
    code = main(["fly", "--target", "1,0,-2", "--connect", f"udpin:127.0.0.1:{free_udp_port()}",
                 "--connect-timeout", "0.3", "--log", str(log), "--quiet"])  # fmt: skip
    assert code == 3
    run = json.loads((log / "run.json").read_text())
    assert run["command"].startswith("offboard fly --target 1,0,-2")
    assert run["summary"]["exit_code"] == 3


def test_exchanged_data_and_removal_keep_other_files(tmp_path):
    assert not exchanged_data({})
    assert not exchanged_data({"autopilot": None, "telemetry_samples": 0, "bad_packets": 0})
    assert exchanged_data({"autopilot": "PX4"})
    assert exchanged_data({"bad_packets": 3})  # a wrong key: its tlog is worth keeping
    folder = tmp_path / "r"
    folder.mkdir()
    (folder / "run.json").write_text("{}")
    (folder / "offboard.tlog").write_bytes(b"")
    assert remove_run_folder(folder) and not folder.exists()
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    assert not remove_run_folder(folder) and (folder / "notes.txt").exists()


def test_runs_lists_the_last_n_oldest_first(tmp_path, capsys):
    for i in range(5):
        _run_json(
            tmp_path / f"2026010{i}",
            f"2026-01-0{i + 1}T00:00:00+00:00",
            command=f"offboard fly --target {i},0,-5",
            vehicle={"autopilot": "PX4", "system_id": 1},
            summary={"exit_code": 0, "reached": True, "time_to_target_s": 9.25,
                     "autopilot": "PX4", "reason": None},
        )  # fmt: skip
    (tmp_path / "replay-x").mkdir()  # no run.json: not a flight
    assert main(["runs", "--dir", str(tmp_path), "--last", "2", "--json", "-"]) == 0
    out, err = capsys.readouterr()
    runs = json.loads(out)["runs"]
    assert [r["command"] for r in runs] == [
        "offboard fly --target 3,0,-5",
        "offboard fly --target 4,0,-5",
    ]
    assert runs[-1]["outcome"] == "exit 0: reached at 9.25 s"
    assert runs[-1]["vehicle"] == "PX4 sys 1" and runs[-1]["exit_code"] == 0
    assert "2026-01-05T00:00:00+00:00" in err and "replay-x" not in err
    assert len(list_runs(tmp_path)) == 5


def test_a_failed_flight_shows_its_reason(tmp_path):
    _run_json(tmp_path / "a", "2026-01-01T00:00:00+00:00",
              summary={"exit_code": 5, "reached": False, "autopilot": "PX4",
                       "reason": "telemetry lost"})  # fmt: skip
    e = read_entry(tmp_path / "a")
    assert e.outcome == "exit 5: not reached; telemetry lost" and e.exit_code == 5
    assert e.command == "offboard fly" and e.vehicle == "-"


_KEYS = st.sampled_from(
    ["summary", "vehicle", "started_utc", "command", "exit_code", "reached",
     "time_to_target_s", "reason", "autopilot", "system_id"]
)  # fmt: skip
_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(_KEYS, kids, max_size=5),
    max_leaves=12,
)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=200).map(lambda b: b.decode("latin-1")) | _JSON.map(json.dumps))
def test_any_run_json_is_listed_without_a_traceback(tmp_path_factory, text):
    folder = tmp_path_factory.mktemp("runs") / "r"
    folder.mkdir()
    (folder / "run.json").write_text(text, encoding="utf-8")
    e = read_entry(folder)
    assert isinstance(e.outcome, str) and e.folder == str(folder)
    assert isinstance(e.started_utc, str) and isinstance(e.command, str)


def test_a_demo_with_json_dash_prints_only_json_and_is_listed(tmp_path):
    log = tmp_path / "runs" / "demo"
    p = subprocess.run(
        [PY, "-m", "offboard", "demo", "--seed", "1", "--duration", "2", "--log", str(log),
         "--json", "-"],
        cwd=tmp_path, capture_output=True, text=True, timeout=240,
        env={**os.environ, "MAVLINK20": "1"},
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    summary = json.loads(p.stdout)  # stdout holds the JSON alone
    assert summary["log_dir"] == str(log) and summary["steps"] > 50
    assert "waiting for a vehicle" in p.stderr  # the human output went to stderr
    run = json.loads((log / "run.json").read_text())
    assert run["command"].startswith("offboard demo --seed 1")
    [entry] = list_runs(tmp_path / "runs")
    assert entry.command == run["command"] and entry.vehicle == "PX4 sys 1"
    assert entry.outcome.startswith("exit 0: ")
