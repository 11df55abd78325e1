"""The stub over the wire with clients that are not ours: the spec-following pymavlink script
(tests/clients/spec_client.py, no project imports) against both personalities, a ground station
beside the controller, and one ACK per command through the socket."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
from stub_helpers import StubProcess

from offboard.demo import free_udp_port

CLIENT = Path(__file__).parent / "clients" / "spec_client.py"
ENV = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_spec_following_client_flies_the_stub(tmp_path: Path, autopilot: str) -> None:
    port = free_udp_port()
    stub = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_stub",
            "--connect",
            f"udpout:127.0.0.1:{port}",
            "--autopilot",
            autopilot,
            "--json",
            str(tmp_path / "vehicle.json"),
        ],
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    try:
        r = subprocess.run(
            [
                sys.executable,
                str(CLIENT),
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--autopilot",
                autopilot,
                "--json",
                str(tmp_path / "client.json"),
            ],
            capture_output=True,
            text=True,
            timeout=120,
            env=ENV,
        )
        report = json.loads((tmp_path / "client.json").read_text())
        assert r.returncode == 0, (report["steps"], r.stderr[-2000:])
        assert stub.poll() is None  # alive
    finally:
        stub.terminate()
        _, err = stub.communicate(timeout=20)
    assert stub.returncode == 0, err
    ardupilot = autopilot == "ardupilot"
    assert report["autopilot"] == (3 if ardupilot else 12)
    caps = report["capabilities"]
    assert caps & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    names = set(report["params"])
    assert ("GUID_OPTIONS" in names) == ardupilot and ("COM_OF_LOSS_T" in names) != ardupilot
    for t in ("GLOBAL_POSITION_INT", "HOME_POSITION", "GPS_RAW_INT", "SYS_STATUS", "STATUSTEXT"):
        assert report["seen"].get(t, 0) > 0, t
    vehicle = json.loads((tmp_path / "vehicle.json").read_text())
    assert vehicle["autopilot"] == autopilot and vehicle["params"].keys() == names
    assert not vehicle["armed"]


def _acks_for(conn, command: int, window: float, first_within: float = 5.0) -> int:
    """ACKs for ``command``: waits up to ``first_within`` s for the first (a loaded machine may
    delay it), then counts duplicates arriving within ``window`` s after it."""
    n = 0
    end = time.monotonic() + first_within
    while time.monotonic() < end:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.05)
        if m is not None and m.command == command:
            n += 1
            if n == 1:
                end = time.monotonic() + window
    return n


def test_each_command_over_the_wire_gets_one_ack_and_the_stub_lives(tmp_path: Path) -> None:
    values = (0.0, 1.0, -1.0, math.nan, math.inf, -math.inf, 3e38, 70000.0, float(2**31))
    with StubProcess("--json", str(tmp_path / "v.json")) as stub:
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{stub.port}", source_system=77, source_component=190
        )
        sent = 0
        for command in (400, 176, 21, 17, 410, 510, 511, 512, 520, 31337):
            for value in values:
                conn.mav.command_long_send(1, 1, command, 0, value, *([math.nan] * 6))
                sent += 1
                assert _acks_for(conn, command, 0.15) == 1, (command, value)
        conn.mav.ping_send(5, 9, 0, 0)
        pong = conn.recv_match(type="PING", blocking=True, timeout=3)
        assert pong is not None and pong.seq == 9
        code, err = stub.terminate()
    assert code == 0, err
    doc = json.loads((tmp_path / "v.json").read_text())
    assert doc["packets_received"] >= sent


def test_a_ground_station_watches_while_the_controller_flies(tmp_path: Path) -> None:
    ctl_port, gcs_port = free_udp_port(), free_udp_port()
    stub = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_stub",
            "--connect",
            f"udpout:127.0.0.1:{ctl_port}",
            "--gcs",
            f"udpout:127.0.0.1:{gcs_port}",
            "--json",
            str(tmp_path / "v.json"),
        ],
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    ctl = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ctl_port}", source_system=245)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    try:
        for conn in (ctl, gcs):
            assert conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10)
            assert conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=10)
        # the ground station's command is answered to the ground station only
        gcs.mav.command_long_send(1, 1, 512, 0, 148.0, *([math.nan] * 6))
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.command == 512 and ack.target_system == 255
        assert gcs.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5) is not None
        assert _acks_for(ctl, 512, 0.5, first_within=0.5) == 0
        # the controller's parameter change is seen by the ground station (PARAM_VALUE to all)
        ctl.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 2.0, 9)
        pv = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        assert pv is not None and pv.param_id == "COM_OF_LOSS_T" and pv.param_value == 2.0
    finally:
        stub.terminate()
        _, err = stub.communicate(timeout=20)
        ctl.close()
        gcs.close()
    assert stub.returncode == 0, err
    doc = json.loads((tmp_path / "v.json").read_text())
    peers = doc["peers"]
    assert set(peers) == {f"udp 127.0.0.1:{ctl_port}", f"udp 127.0.0.1:{gcs_port}"}
    assert peers[f"udp 127.0.0.1:{gcs_port}"]["commands"] == 1
    assert all(p["sent"] > 10 for p in peers.values())
    assert doc["params"]["COM_OF_LOSS_T"] == 2.0
