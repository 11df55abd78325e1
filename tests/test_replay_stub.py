"""``sitl-stub --replay FILE.tlog [--speed X]``: a recorded vehicle's stream played over UDP."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as d2
from test_replay_build import flight_records, gcs_records, merge, packer, tlog_bytes, write_tlog

from sitl_stub.replay import ReplayError, playlist

PY = sys.executable
ENV = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}


def recorded_log(tmp_path: Path) -> Path:
    d, mav = packer(2, 1, 1)
    ack = (1_700_000_000_500_000, bytes(d.MAVLink_command_ack_message(176, 0).pack(mav)))
    recs = merge(flight_records(2.0, sysid=1), gcs_records(2.0), [ack])
    return write_tlog(tmp_path / "rec.tlog", recs)


def test_playlist_is_the_chosen_systems_packets_without_its_acks(tmp_path):
    data = recorded_log(tmp_path).read_bytes()
    pl = playlist(data, speed=4.0)
    assert pl.system_id == 1
    rx = d2.MAVLink(None)
    types = [rx.decode(bytearray(p)).get_type() for p in pl.packets]
    assert "COMMAND_ACK" not in types and types.count("LOCAL_POSITION_NED") == 40
    assert all(rx.decode(bytearray(p)).get_srcSystem() == 1 for p in pl.packets)
    assert pl.due_s[0] == 0.0 and np.all(np.diff(pl.due_s) >= 0)
    assert pl.span_s == pytest.approx(1.9502 / 4.0, abs=1e-3)
    assert playlist(data, system_id=1, speed=1.0).span_s == pytest.approx(1.9502, abs=1e-3)
    with pytest.raises(ReplayError, match="no autopilot with system id 9"):
        playlist(data, system_id=9)
    with pytest.raises(ReplayError, match="empty"):
        playlist(b"")
    with pytest.raises(ReplayError, match="not a tlog"):
        playlist(b"hello" * 100)
    with pytest.raises(ReplayError, match="no autopilot"):
        playlist(tlog_bytes(gcs_records(2.0)))


def _receive_all(sock: socket.socket, quiet_s: float) -> list:
    """Messages until nothing arrives for quiet_s."""
    rx = d2.MAVLink(None)
    out = []
    sock.settimeout(quiet_s)
    while True:
        try:
            data, addr = sock.recvfrom(65535)
        except TimeoutError:
            return out
        out.extend((m, addr) for m in rx.parse_buffer(data) or [])


def test_replay_plays_at_the_recorded_timing_and_acks_commands(tmp_path):
    tlog = recorded_log(tmp_path)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    js = tmp_path / "stub.json"
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "sitl_stub",
            "--replay",
            str(tlog),
            "--speed",
            "4",
            "--connect",
            f"udpout:127.0.0.1:{port}",
            "--json",
            str(js),
        ],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        stdin=subprocess.DEVNULL,
        env=ENV,
    )
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert "replaying system 1" in line, line
        rx = d2.MAVLink(None)
        sock.settimeout(30)
        data, stub_addr = sock.recvfrom(65535)  # the first packet
        first = rx.parse_buffer(data)
        _, tx = packer(2, 245, 191)
        sock.sendto(
            bytes(d2.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(tx)),
            stub_addr,
        )
        sock.sendto(
            bytes(
                d2.MAVLink_set_attitude_target_message(
                    10, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.5
                ).pack(tx)
            ),
            stub_addr,
        )
        got = [m for m, _ in _receive_all(sock, 3.0)] + list(first or [])
        assert proc.wait(30) == 0
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        sock.close()
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1  # ours; the recorded one is not played
    assert acks[0].command == 176 and acks[0].result == 0 and acks[0].get_srcSystem() == 1
    assert acks[0].target_system == 245
    lpn = sorted(m.time_boot_ms for m in got if m.get_type() == "LOCAL_POSITION_NED")
    assert lpn == [10_000 + 50 * k for k in range(40)]
    assert all(m.get_srcSystem() == 1 for m in got)
    assert elapsed >= 1.95 / 4  # never ahead of the recorded timing
    counters = json.loads(js.read_text())
    assert counters["commands_acked"] == 1 and counters["setpoints_received"] == 1
    assert counters["packets_sent"] == counters["packets"]


def test_udpin_replay_waits_for_a_peer(tmp_path):
    tlog = recorded_log(tmp_path)
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "sitl_stub",
            "--replay",
            str(tlog),
            "--speed",
            "20",
            "--connect",
            "udpin:127.0.0.1:0",
        ],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        stdin=subprocess.DEVNULL,
        env=ENV,
    )
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        port = int(line.rsplit(":", 1)[1].split()[0])
        time.sleep(0.3)
        assert proc.poll() is None  # nobody talked yet: nothing played, still waiting
        _, tx = packer(2, 245, 191)
        sock.sendto(
            bytes(d2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(tx)), ("127.0.0.1", port)
        )
        got = _receive_all(sock, 3.0)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        sock.close()
    assert sum(1 for m, _ in got if m.get_type() == "LOCAL_POSITION_NED") == 40


@pytest.mark.parametrize(
    "args,words",
    [
        (["--replay", "/nonexistent.tlog"], "cannot read"),
        (["--replay", "EMPTY"], "empty"),
        (["--replay", "REC", "--speed", "0"], "--speed"),
        (["--replay", "REC", "--system", "7"], "no autopilot with system id 7"),
        (["--speed", "2"], "need --replay"),
    ],
)
def test_replay_bad_input_is_one_line_exit_2(tmp_path, args, words):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    rec = recorded_log(tmp_path)
    args = [str(empty) if a == "EMPTY" else str(rec) if a == "REC" else a for a in args]
    p = subprocess.run(
        [PY, "-m", "sitl_stub", *args], capture_output=True, text=True, timeout=60, env=ENV
    )
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in p.stderr
