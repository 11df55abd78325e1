"""``offboard replay`` on hand-built tlogs: bad input, damaged files, systems, outputs, contract."""

from __future__ import annotations

import csv
import json
import os
import struct
from pathlib import Path

import pytest
from cli_helpers import offboard
from test_replay_build import (
    ARDUPILOT,
    KEY,
    flight_records,
    gcs_records,
    merge,
    tlog_bytes,
    write_tlog,
)

from offboard.cli import main

CONTRACT = {
    "messages",
    "by_type",
    "bad_data",
    "position_samples",
    "rows_written",
    "span_s",
    "commands_compared",
    "commands_matched",
    "first_mismatch",
    "warnings",
    "messages_per_s",
}


def replay(tmp_path: Path, tlog: Path, *extra: str) -> tuple[int, dict | None]:
    js = tmp_path / "r.json"
    js.unlink(missing_ok=True)
    code = main(
        ["replay", str(tlog), "--out", str(tmp_path / "out"), "--json", str(js), "--quiet", *extra]
    )
    return code, (json.loads(js.read_text()) if js.exists() else None)


def rows(tmp_path: Path) -> list[dict[str, str]]:
    with open(tmp_path / "out" / "replay.csv", newline="") as fh:
        return list(csv.DictReader(fh))


# --- bad input: one line, exit 2, no traceback ---------------------------------------------------


@pytest.mark.parametrize("kind", ["empty", "missing", "text", "random", "directory"])
def test_bad_input_is_one_line_exit_2(tmp_path, kind, capsys):
    path = tmp_path / "x.tlog"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("this is not a telemetry log\n" * 50)
    elif kind == "random":
        path.write_bytes(os.urandom(0) + bytes((i * 97 + 13) % 251 for i in range(20000)))
    elif kind == "directory":
        path.mkdir()
    for extra in ([], ["--summary-only"]):
        p = offboard(capsys, "replay", str(path), "--out", str(tmp_path / "o"), *extra)
        assert p.returncode == 2, (kind, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
        assert lines[0].startswith("offboard replay: error: ")
        words = {
            "empty": "empty",
            "missing": "no such file",
            "text": "not a tlog",
            "random": "not a tlog",
            "directory": "directory",
        }[kind]
        assert words in lines[0]


@pytest.mark.parametrize(
    "args",
    [
        ["--particles", "0"],
        ["--system", "300"],
        ["--seed", "-1"],
        ["--seed", "x"],
        ["--target", "1,2"],
        ["--bogus"],
    ],
)
def test_bad_flags_are_usage_errors(tmp_path, args, capsys):
    tlog = write_tlog(tmp_path / "f.tlog", flight_records(1.0))
    with pytest.raises(SystemExit) as e:
        code = main(["replay", str(tlog), *args])
        raise SystemExit(code)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("error" in err[0] or "unknown flag" in err[0])


def test_a_bad_config_file_is_a_usage_error(tmp_path, capsys):
    tlog = write_tlog(tmp_path / "f.tlog", flight_records(1.0))
    cfg = tmp_path / "c.toml"
    cfg.write_text("[filter]\nparticls = 3\n")
    assert main(["replay", str(tlog), "--config", str(cfg), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "particls" in err[0]


# --- logs of other systems: MAVLink 1 and 2, signed, damaged --------------------------------------


@pytest.mark.parametrize(
    "version,key", [(1, None), (2, None), (2, KEY)], ids=["v1", "v2", "signed"]
)
def test_a_foreign_log_replays_one_row_per_position_sample(tmp_path, version, key):
    tlog = write_tlog(tmp_path / "f.tlog", flight_records(3.0, version=version, key=key))
    code, r = replay(tmp_path, tlog)
    assert code == 0
    assert CONTRACT <= set(r)
    assert r["position_samples"] == 60 and r["rows_written"] == 60
    assert r["commands_compared"] == 0 and r["first_mismatch"] is None and r["warnings"] == []
    assert r["by_type"]["LOCAL_POSITION_NED"] == 60 and r["bad_data"] == 0
    assert r["scan"]["mavlink_versions"] == {str(version): r["messages"]}
    assert r["scan"]["signed"] == (r["messages"] if key else 0)
    assert r["controller_steps"] == 60 and r["own_log"] is False
    assert r["target_ned_m"] == [0.0, 0.0, 0.0]  # no target in the log: hold the first sample
    got = rows(tmp_path)
    assert len(got) == 60
    assert [float(x["t_s"]) for x in got] == [10.0 + k * 0.05 for k in range(60)]
    first = got[0]
    assert first["stepped"] == "1" and first["rec_thrust"] == "" and first["match"] == ""
    assert 0.0 <= float(first["thrust"]) <= 1.0 and float(first["ess"]) > 0
    assert float(got[40]["meas_n_m"]) == pytest.approx(0.2, abs=1e-6)
    assert float(got[40]["meas_roll_rad"]) == pytest.approx(0.01, abs=1e-6)


def test_same_log_same_seed_same_csv_and_seed_changes_it(tmp_path):
    tlog = write_tlog(tmp_path / "f.tlog", flight_records(2.0))
    assert replay(tmp_path, tlog, "--seed", "5")[0] == 0
    a = (tmp_path / "out" / "replay.csv").read_text()
    assert replay(tmp_path, tlog, "--seed", "5")[0] == 0
    assert (tmp_path / "out" / "replay.csv").read_text() == a
    assert replay(tmp_path, tlog, "--seed", "6", "--particles", "30")[0] == 0
    assert (tmp_path / "out" / "replay.csv").read_text() != a


def test_truncated_last_record_and_garbage_use_everything_readable(tmp_path):
    recs = flight_records(3.0)
    blobs = [struct.pack(">Q", t) + p for t, p in recs]
    blobs.insert(30, b"\xfe\x00garbage\xfd\xfd" * 7)
    blobs.insert(100, bytes(range(256)))
    data = b"".join(blobs)[:-7]  # the last LOCAL_POSITION_NED cut short
    code, r = replay(tmp_path, write_tlog(tmp_path / "d.tlog", data))
    assert code == 0
    assert r["position_samples"] == 59 and r["rows_written"] == 59
    text = " ".join(r["warnings"])
    assert "cut short" in text and "garbage" in text
    assert r["scan"]["garbage_bytes"] == 7 * 11 + 256 and r["scan"]["truncated_bytes"] > 0


def test_bad_crc_packets_are_counted_as_bad_data_and_skipped(tmp_path):
    recs = flight_records(2.0)
    bad = bytearray(recs[5][1])
    bad[-3] ^= 0xFF
    recs[5] = (recs[5][0], bytes(bad))
    code, r = replay(tmp_path, write_tlog(tmp_path / "c.tlog", recs))
    assert code == 0 and r["bad_data"] == 1 and r["messages"] == len(recs)
    assert any("bad CRC" in w for w in r["warnings"])


def test_no_local_position_is_exit_2_naming_what_it_has_summary_still_works(tmp_path, capsys):
    tlog = write_tlog(
        tmp_path / "n.tlog", merge(flight_records(2.0, positions=False), gcs_records(2.0))
    )
    code, r = replay(tmp_path, tlog)
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "no LOCAL_POSITION_NED" in err[0] and "ATTITUDE 40" in err[0] and "HEARTBEAT" in err[0]
    assert not (tmp_path / "out" / "replay.csv").exists()
    code, r = replay(tmp_path, tlog, "--summary-only")
    assert code == 0 and CONTRACT <= set(r)
    assert r["position_samples"] == 0 and r["rows_written"] == 0 and r["by_type"]["ATTITUDE"] == 40


def test_summary_only_scans_and_writes_no_rows(tmp_path, capsys):
    recs = merge(flight_records(3.0, sysid=1), gcs_records(3.0))
    code = main(
        [
            "replay",
            str(write_tlog(tmp_path / "s.tlog", recs)),
            "--summary-only",
            "--json",
            str(tmp_path / "s.json"),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    assert code == 0
    r = json.loads((tmp_path / "s.json").read_text())
    assert CONTRACT <= set(r) and r["rows_written"] == 0 and r["messages"] == len(recs)
    assert r["position_samples"] == 60 and r["span_s"] == pytest.approx(2.95, abs=0.01)
    assert r["messages_per_s"] > 0
    sc = r["scan"]
    assert sc["by_system"] == {"1/1": len(recs) - 3, "255/190": 3}
    assert {
        "rates_hz",
        "largest_gaps",
        "position_gaps",
        "mavlink_versions",
        "bad_crc",
        "garbage_bytes",
        "truncated_bytes",
        "autopilots",
    } <= set(sc)
    assert not (tmp_path / "out").exists()
    out = capsys.readouterr().out
    assert "messages/s" in out and "LOCAL_POSITION_NED" in out


# --- several systems -----------------------------------------------------------------------------


def test_the_autopilot_with_positions_is_chosen_and_system_selects(tmp_path, capsys):
    recs = merge(
        flight_records(2.0, sysid=3, positions=False, autopilot=ARDUPILOT),
        flight_records(2.0, sysid=1, version=1),
        flight_records(3.0, sysid=2, boot_ms0=50_000),
        gcs_records(3.0),
    )
    tlog = write_tlog(tmp_path / "m.tlog", recs)
    code, r = replay(tmp_path, tlog)
    assert code == 0 and r["system_id"] == 1 and r["rows_written"] == 40
    code, r = replay(tmp_path, tlog, "--system", "2")
    assert code == 0 and r["system_id"] == 2 and r["rows_written"] == 60
    assert float(rows(tmp_path)[0]["t_s"]) == 50.0
    capsys.readouterr()
    code, _ = replay(tmp_path, tlog, "--system", "3")
    assert code == 2 and "sends no LOCAL_POSITION_NED" in capsys.readouterr().err
    code, _ = replay(tmp_path, tlog, "--system", "255")
    err = capsys.readouterr().err
    assert code == 2 and "no autopilot with system id 255" in err and "3, 1, 2" in err


def test_irregular_gaps_propagate_and_long_ones_reinitialize(tmp_path):
    recs = flight_records(3.0, rate_hz=10)
    jump = {10: 700_000, 20: 7_000_000}  # a 0.8 s gap and a 7.1 s gap in vehicle time
    out, shift = [], 0
    from test_replay_build import d2, packer

    _, mav = packer(2)
    for k, (t, p) in enumerate(recs):
        shift += jump.get(k // 3, 0) if k % 3 == 0 else 0
        out.append((t + shift, p))
    # rebuild the packets with shifted time_boot_ms so vehicle time has the same gaps
    rebuilt = []
    for t, p in out:
        m = d2.MAVLink(None).decode(bytearray(p))
        if hasattr(m, "time_boot_ms"):
            m.time_boot_ms = 10_000 + (t - out[0][0]) // 1000
        rebuilt.append((t, bytes(m.pack(mav))))
    code, r = replay(tmp_path, write_tlog(tmp_path / "g.tlog", rebuilt))
    # the first sample after the 7.1 s gap is beyond the clock jump bound (5 s): the candidate
    # of a jump, confirmed by the next one (issue 12); the 0.8 s gap is a gap
    assert code == 0 and r["rows_written"] == 29 and r["controller_steps"] == 29
    assert r["filter_resets"] == 1
    assert any("re-initialized 1 times" in w for w in r["warnings"])


# --- outputs -------------------------------------------------------------------------------------


def test_plot_writes_a_png_or_says_why_not(tmp_path, capsys):
    tlog = write_tlog(tmp_path / "p.tlog", flight_records(1.0))
    assert main(["replay", str(tlog), "--out", str(tmp_path / "out"), "--plot"]) == 0
    out = capsys.readouterr().out
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "matplotlib is not installed" in out
        assert not (tmp_path / "out" / "replay_flight.png").exists()
    else:
        for name in ("replay_flight.png", "replay_commands.png"):
            assert (tmp_path / "out" / name).read_bytes()[:4] == b"\x89PNG"


def test_no_progress_bar_when_stderr_is_not_a_terminal(tmp_path, capsys):
    tlog = write_tlog(tmp_path / "p.tlog", flight_records(1.0))
    assert main(["replay", str(tlog), "--out", str(tmp_path / "out")]) == 0
    assert "\r" not in capsys.readouterr().err


def test_unwritable_output_is_one_line_not_a_traceback(tmp_path, capsys):
    tlog = write_tlog(tmp_path / "p.tlog", flight_records(1.0))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code = main(["replay", str(tlog), "--out", str(blocker / "sub")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "cannot write" in err[0]


def test_default_out_dir_is_under_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    tlog = write_tlog(tmp_path / "p.tlog", flight_records(1.0))
    assert main(["replay", str(tlog), "--quiet"]) == 0
    made = list((tmp_path / "runs").glob("replay-p-*/replay.csv"))
    assert len(made) == 1


def test_tlog_bytes_roundtrip_sanity():
    assert tlog_bytes([(1, b"\xfe")]) == b"\0" * 7 + b"\x01\xfe"
