"""Our session's handshake against the real ArduCopter SITL and the stub's ArduPilot personality:
the same modes, the same ACK results, the streams it needs seen on both.

Needs ../shared/sitl/arducopter (skipped with one line where it is absent). The real SITL passes
its pre-arm checks after ~27 s of its time and has a position after ~40 s: it boots at
``--speedup`` BOOT_SPEEDUP and is set back to real time (SIM_SPEEDUP = 1) before the handshake,
so the test takes about 15 s instead of 50.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sitl import arducopter_run_sh, skip_reason

from offboard.demo import free_udp_port
from offboard.interfaces import Command
from offboard.link.connection import Connection
from offboard.link.session import Session, SessionSettings
from offboard.protocol.dialect import mavlink

NEEDED = ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "SYS_STATUS", "COMMAND_ACK")
ENV = {**os.environ, "MAVLINK20": "1"}
BOOT_SPEEDUP = 10

pytestmark = [pytest.mark.sitl, pytest.mark.slow]


def _prepare(conn: Connection, timeout_s: float, real_time: bool) -> None:
    """Before the session: GUID_OPTIONS = 8, position requested, pre-arm passed, a position;
    real_time: then SIM_SPEEDUP = 1 (a SITL booted faster than real time) confirmed."""
    end = time.monotonic() + timeout_s
    prearm = have_pos = have_param = False
    slow = not real_time
    last = 0.0
    while time.monotonic() < end and not (prearm and have_pos and have_param and slow):
        if time.monotonic() - last > 1.0:
            last = time.monotonic()
            if prearm and have_pos and have_param:
                conn.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_SPEEDUP", 1.0, 9))
            conn.send(mavlink.MAVLink_param_set_message(1, 1, b"GUID_OPTIONS", 8.0, 6))
            for msg_id in (1, 30, 32):  # SYS_STATUS, ATTITUDE, LOCAL_POSITION_NED
                conn.send(
                    mavlink.MAVLink_command_long_message(
                        1, 1, 511, 0, msg_id, 20_000, 0, 0, 0, 0, 0
                    )
                )
        conn.wait(0.05)
        while (m := conn.receive()) is not None:
            t = m.get_type()
            if t == "SYS_STATUS":
                prearm = bool(
                    m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
                )
            elif t == "LOCAL_POSITION_NED":
                have_pos = True
            elif t == "PARAM_VALUE" and m.param_id == "GUID_OPTIONS":
                have_param = m.param_value == 8
            elif t == "PARAM_VALUE" and m.param_id == "SIM_SPEEDUP":
                slow = m.param_value == 1
    assert prearm and have_pos and have_param and slow, (prearm, have_pos, have_param, slow)
    drain = time.monotonic() + 1.0  # the ACKs of the requests above are not the session's
    while time.monotonic() < drain:
        conn.wait(0.05)
        while conn.receive() is not None:
            pass


def handshake(url: str, hover: float, timeout_s: float, real_time: bool = False) -> dict:
    """Run our Session to ACTIVE, then land; -> modes, ACK results and messages seen (real_time:
    set SIM_SPEEDUP = 1 first)."""
    conn = Connection(url)
    try:
        _prepare(conn, timeout_s, real_time)
        s = Session(hover, SessionSettings(land=True, connect_timeout_s=10.0))
        modes: list[str] = []
        results: list[tuple[int, int]] = []
        seen: set[str] = set()
        end = time.monotonic() + 90.0
        stopped = False
        while not s.finished and time.monotonic() < end:
            now = time.monotonic()
            while (m := conn.receive()) is not None:
                seen.add(m.get_type())
                if m.get_type() == "COMMAND_ACK" and m.target_system == 245:
                    results.append((int(m.command), int(m.result)))
                obs = s.receive(m, now)
                if obs is not None and not s.answer(obs, now) and s.controlling:
                    s.command(Command(obs.t_s, hover, np.zeros(3)), now)
                v = s.vehicle
                if v is not None and (not modes or modes[-1] != v.mode):
                    modes.append(v.mode)
            if s.controlling and not stopped and s.active_since and now - s.active_since > 1.0:
                s.stop(now)
                stopped = True
            for msg in s.poll(now).messages:
                conn.send(msg)
            conn.wait(0.01)
        return {"modes": modes, "results": results, "seen": seen, "outcome": s.outcome}
    finally:
        conn.close()


def test_handshake_matches_real_arducopter(tmp_path: Path) -> None:
    sitl_run = arducopter_run_sh()
    if sitl_run is None:
        pytest.skip(skip_reason("arducopter") or "no ArduCopter SITL")
    port = free_udp_port()
    sitl = subprocess.Popen(
        [
            str(sitl_run),
            str(tmp_path / "sitl"),
            "--serial0",
            f"udpclient:127.0.0.1:{port}",
            "--speedup",
            str(BOOT_SPEEDUP),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        real = handshake(f"udpin:127.0.0.1:{port}", 0.37, 90.0, real_time=True)
    finally:
        os.killpg(sitl.pid, signal.SIGTERM)
        try:
            sitl.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(sitl.pid, signal.SIGKILL)
            sitl.wait(5)
    port = free_udp_port()
    stub = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_stub",
            "--autopilot",
            "ardupilot",
            "--connect",
            f"udpout:127.0.0.1:{port}",
        ],
        stderr=subprocess.DEVNULL,
        env=ENV,
    )
    try:
        ours = handshake(f"udpin:127.0.0.1:{port}", 0.5, 30.0)
    finally:
        stub.terminate()
        stub.wait(20)
    print("real:", real["modes"], real["results"])
    print("stub:", ours["modes"], ours["results"])
    assert ours["modes"] == real["modes"]
    assert [r for _c, r in ours["results"]] == [r for _c, r in real["results"]]
    assert [c for c, _r in ours["results"]] == [c for c, _r in real["results"]]
    for name in NEEDED:
        assert name in real["seen"] and name in ours["seen"], name
    assert ours["outcome"] == real["outcome"]
