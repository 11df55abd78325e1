"""The sitl-stub command: flags, start-up line, records (tlog, truth.csv, JSON), signals."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from stub_helpers import Client, StubProcess, fly_lockstep, mav, read_truth, stub_thread

from offboard.model.params import VehicleParams
from sitl_stub.__main__ import main

TRUTH_COLUMNS = (
    "t_s,pos_n_m,pos_e_m,pos_d_m,vel_n_m_s,vel_e_m_s,vel_d_m_s,roll_rad,pitch_rad,"
    "yaw_rad,thrust_cmd,mode,armed"
).split(",")


@pytest.mark.parametrize(
    "argv",
    [
        ["--drop", "2"],
        ["--duplicate", "-0.1"],
        ["--rate-hz", "0"],
        ["--rate-hz", "2000"],
        ["--wind", "1,2"],
        ["--wind", "1,2,nan"],
        ["--gust", "x"],
        ["--latency-ms", "-5"],
        ["--connect", "tcp:127.0.0.1:5760"],
        ["--connect", "udpout:127.0.0.1:0"],
        ["--connect", "udpin:nohostport"],
        ["--seed", "1.5"],
        ["--offboard-loss-timeout", "0"],
        ["--config", "/nonexistent/stub.toml"],
        ["--signing-key", "/nonexistent/key"],
        ["--signing-key", "x", "--signing-passphrase", "y"],
        ["--no-such-flag"],
    ],
)
def test_bad_flags_are_one_line_and_exit_2(
    argv: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sitl-stub: error:"), err
    assert "Traceback" not in err


def test_bad_config_and_key_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle]\nmass_kg = -1\n")
    assert main(["--config", str(bad)]) == 2
    assert "vehicle.mass_kg" in capsys.readouterr().err
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[vehicle]\nmass = 1\n")
    assert main(["--config", str(unknown)]) == 2
    assert "vehicle.mass" in capsys.readouterr().err
    short = tmp_path / "short.key"
    short.write_bytes(b"0123")
    assert main(["--signing-key", str(short)]) == 2
    err = capsys.readouterr().err
    assert "32 bytes" in err and err.count("\n") == 1


def test_config_gives_the_vehicle_its_true_parameters(tmp_path: Path) -> None:
    """A heavier vehicle than the controller believes: the nominal hover thrust sinks it."""
    cfg = tmp_path / "heavy.toml"
    cfg.write_text("[vehicle]\nmass_kg = 0.5\n")
    nominal = VehicleParams().hover_thrust

    def policy(t_ms: int, msg: object, c: Client) -> tuple[float, tuple[float, float, float]]:
        if t_ms == 100:
            assert c.arm() == mav.MAV_RESULT_ACCEPTED
            assert c.set_mode(6) == mav.MAV_RESULT_ACCEPTED
        if t_ms < 100:
            return 0.0, (0.0, 0.0, 0.0)
        return (0.8 if t_ms < 1500 else nominal), (0.0, 0.0, 0.0)

    with stub_thread(
        "--lockstep", "--config", str(cfg), "--no-noise", "--log", str(tmp_path)
    ) as srv:
        assert srv.vehicle.p.mass_kg == 0.5
        fly_lockstep(Client(srv.local_address[1]), policy, until_ms=4000)
    rows = read_truth(tmp_path / "truth.csv")
    d = np.array([float(r["pos_d_m"]) for r in rows])
    vd = np.array([float(r["vel_d_m_s"]) for r in rows])
    assert d[150] < -0.5 and vd[-1] > 0.5  # climbed, then sinks at the controller's hover


def test_process_records_and_sigterm(tmp_path: Path) -> None:
    """Real time subprocess: start-up line, SIGTERM ends it cleanly with every record written."""
    log = tmp_path / "log"
    out = tmp_path / "stub.json"
    with StubProcess("--log", str(log), "--json", str(out), "--seed", "5") as stub:
        assert "listening on udp 127.0.0.1:" in stub.first_line
        c = Client(stub.port)
        c.heartbeat()
        assert c.wait_heartbeat() is not None
        assert c.arm() == mav.MAV_RESULT_ACCEPTED
        for _ in range(30):
            c.setpoint(0.1)
            c.recv("LOCAL_POSITION_NED", timeout=1)
        c.raw(b"\x00garbage\xfd\x09")  # garbage, then a truncated packet
        assert c.set_mode(6) == mav.MAV_RESULT_ACCEPTED
        time.sleep(0.3)
        code, err = stub.terminate()
        c.close()
    assert code == 0 and "Traceback" not in err
    doc = json.loads(out.read_text())
    for key in ("packets_received", "packets_rejected", "setpoints_applied", "failsafes"):
        assert key in doc
    assert doc["packets_rejected"]["garbage"] == 1 and doc["packets_rejected"]["truncated"] == 1
    assert doc["setpoints_applied"] == 0 and doc["failsafes"] == 0  # armed in LOITER, not OFFBOARD
    assert doc["packets_received"] >= 33
    rows = read_truth(log / "truth.csv")
    assert list(rows[0])[: len(TRUTH_COLUMNS)] == TRUTH_COLUMNS
    assert len(rows) > 20 and rows[-1]["mode"] == "OFFBOARD" and rows[-1]["armed"] == "1"
    # the tlog: both directions, readable by pymavlink and by mavlogdump
    conn = __import__("pymavlink.mavutil", fromlist=["x"]).mavlink_connection(
        str(log / "vehicle.tlog")
    )
    seen: dict[tuple[str, int], int] = {}
    stamps = []
    while (m := conn.recv_match()) is not None:
        if m.get_type() == "BAD_DATA":
            raise AssertionError("bad data in the tlog")
        key = (m.get_type(), m.get_srcSystem())
        seen[key] = seen.get(key, 0) + 1
        stamps.append(m._timestamp)
    assert seen[("HEARTBEAT", 1)] >= 1 and seen[("HEARTBEAT", 255)] >= 1
    assert seen[("SET_ATTITUDE_TARGET", 255)] == 30 and seen[("COMMAND_ACK", 1)] >= 2
    assert seen[("LOCAL_POSITION_NED", 1)] > 20
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60
    dump = subprocess.run(
        ["mavlogdump.py", "--types", "COMMAND_ACK", str(log / "vehicle.tlog")],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "MAVLINK20": "1"},
    )
    assert dump.returncode == 0 and "COMMAND_ACK" in dump.stdout


def test_signed_tlog_has_signatures_stripped(tmp_path: Path) -> None:
    key = bytes(range(32))
    key_file = tmp_path / "k"
    key_file.write_bytes(key)
    with stub_thread("--signing-key", str(key_file), "--log", str(tmp_path)) as srv:
        c = Client(srv.local_address[1], key=key)
        c.heartbeat()
        assert c.arm() == mav.MAV_RESULT_ACCEPTED
        c.close()
    raw = (tmp_path / "vehicle.tlog").read_bytes()
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tmp_path / "vehicle.tlog"))
    seen = set()
    while (m := conn.recv_match()) is not None:
        assert m.get_type() != "BAD_DATA"  # CRCs recomputed after stripping
        assert m.get_msgbuf()[2] & 1 == 0  # not flagged as signed
        seen.add((m.get_type(), m.get_srcSystem()))
    assert {("HEARTBEAT", 255), ("COMMAND_LONG", 255), ("COMMAND_ACK", 1)} <= seen
    assert len(raw) > 0


def test_duration_and_sigint(tmp_path: Path) -> None:
    out = tmp_path / "a.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "sitl_stub",
            "--connect",
            "udpin:127.0.0.1:0",
            "--duration",
            "0.3",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 0 and proc.stderr.count("\n") == 1
    assert json.loads(out.read_text())["sim_time_s"] == pytest.approx(0.3)
    # SIGINT (Ctrl-C) ends it cleanly too; udpout to a port nobody listens on is fine
    out2 = tmp_path / "b.json"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_stub",
            "--connect",
            "udpout:127.0.0.1:9",
            "--json",
            str(out2),
            "--log",
            str(tmp_path / "b"),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stderr is not None
    line = p.stderr.readline()
    assert "sending to udp 127.0.0.1:9" in line
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=20)
    assert p.returncode == 0 and "Traceback" not in err
    assert json.loads(out2.read_text())["sim_time_s"] > 0.1
    assert len(read_truth(tmp_path / "b" / "truth.csv")) > 5
