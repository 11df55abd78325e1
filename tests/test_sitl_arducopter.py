"""Against ArduCopter 4.6 SITL (../shared/sitl/arducopter or $OFFBOARD_SITL_DIR) over TCP
(``tcp:127.0.0.1:PORT``, as ``run.sh`` listens): one boot for the module, several checks per boot
(a boot costs about 40 s until its pre-arm checks pass and LOCAL_POSITION_NED flows).

GUID_OPTIONS = 8 (thrust is thrust) and ATC_ANGLE_BOOST = 0 (ArduPilot does not divide our
thrust by cos(roll) cos(pitch) a second time) come from an extra defaults file read after the
shared copter.parm. Order matters and is the file's: a flight (pid, from the ground to 0,0,-3) that
waits for the pre-arm checks, its replay, identify on it, a Ctrl-C in the middle of a flight,
and ArduCopter's own guided timeout when our process dies. Nothing asserts on speed.
"""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import sitl

from offboard.cli import main

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.slow,
    pytest.mark.skipif(
        sitl.skip_reason("arducopter") is not None, reason=sitl.skip_reason("arducopter") or ""
    ),
]

GUIDED_NOGPS = 20
PROFILE = "arducopter-sitl"


@pytest.fixture(scope="module")
def copter(tmp_path_factory: pytest.TempPathFactory) -> Iterator[sitl.ArduCopterSitl]:
    work = tmp_path_factory.mktemp("arducopter")
    vehicle = sitl.ArduCopterSitl(work, params={"GUID_OPTIONS": 8, "ATC_ANGLE_BOOST": 0}, tcp=True)
    try:
        vehicle.wait_ready()
        yield vehicle
    finally:
        vehicle.stop()


@pytest.fixture(scope="module")
def flight(copter: sitl.ArduCopterSitl, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One pid flight from the ground to 0,0,-3 for 15 s (after the pre-arm wait); its log."""
    log = tmp_path_factory.mktemp("arducopter-flight") / "log"
    code = main([*sitl.fly_args(copter.url, PROFILE, "0,0,-3", log, 15), "--quiet"])
    assert code == 0, copter.tail()
    return log


def test_flight_reaches_the_target(flight: Path) -> None:
    s = json.loads((flight / "run.json").read_text())["summary"]
    assert s["autopilot"] == "ArduPilot"
    assert s["reached"], s
    assert s["nan_commands"] == 0
    assert s["final_distance_m"] < 0.5
    # The asked telemetry rate came (within 10 %: a loaded machine drops some packets).
    assert s["telemetry_rate_hz"] > 0.9 * s["telemetry_rate_asked_hz"]
    # The vehicle's hover parameter was read and logged; the flight's own estimate is near.
    run = json.loads((flight / "run.json").read_text())
    assert run["vehicle_hover_param"]["name"] == "MOT_THST_HOVER"
    # SITL's holds at about 0.37 (0.003 lower on each later flight); MOT_THST_HOVER says 0.39.
    assert 0.30 < s["hover_thrust_estimate"] < 0.42


def test_replay_reproduces_every_command(flight: Path, tmp_path: Path) -> None:
    sitl.assert_replay_reproduces(flight / "offboard.tlog", tmp_path, 500)


def test_identify_on_the_flight(flight: Path, tmp_path: Path) -> None:
    js = tmp_path / "fit.json"
    assert main(["identify", str(flight / "offboard.tlog"), "--json", str(js), "--quiet"]) == 0
    p = json.loads(js.read_text())["parameters"]
    assert 0.30 < p["hover_thrust"]["value"] < 0.42  # SITL's hold thrust, about 0.35-0.37
    for axis in ("tau_roll_s", "tau_pitch_s"):
        assert 0.005 < p[axis]["value"] < 0.2
    assert 0.0 <= p["latency_s"]["value"] < 0.2
    assert 0.0 < p["drag_h_1_s"]["value"] < 2.0


def test_ctrl_c_leaves_offboard(copter: sitl.ArduCopterSitl, flight: Path, tmp_path: Path) -> None:
    proc = sitl.fly_process(copter.url, PROFILE, tmp_path / "log", "0,0,-3")
    try:
        sitl.wait_for_line(proc, "armed: the controller is flying", 60)
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, out
    assert "holding (LOITER)" in out, out
    s = json.loads((tmp_path / "log" / "run.json").read_text())["summary"]
    assert s["failsafe"] is None and s["steps"] > 50


def test_autopilot_failsafe_when_our_controller_stops(
    copter: sitl.ArduCopterSitl, flight: Path, tmp_path: Path
) -> None:
    """Our process dies in GUIDED_NOGPS (SIGKILL, no way out): after GUID_TIMEOUT (3 s)
    ArduCopter levels and holds altitude by itself; its HEARTBEAT shows it still armed in
    GUIDED_NOGPS (not crashed, not disarmed) and its ATTITUDE shows it level."""
    import math

    from pymavlink import mavutil

    proc = sitl.fly_process(copter.url, PROFILE, tmp_path / "log", "3,0,-3")
    try:
        sitl.wait_for_line(proc, "armed: the controller is flying", 60)
        time.sleep(1.0)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    killed = time.monotonic()
    conn = mavutil.mavlink_connection(copter.url, source_system=250, source_component=191)
    try:
        hb = att = None
        while time.monotonic() - killed < 15.0:
            m = conn.recv_match(type=["HEARTBEAT", "ATTITUDE"], blocking=True, timeout=1.0)
            if m is None or m.get_srcComponent() != 1:
                continue
            if time.monotonic() - killed < 6.0:
                continue  # GUID_TIMEOUT 3 s, then it levels
            if m.get_type() == "HEARTBEAT":
                hb = m
            else:
                att = m
            if hb is not None and att is not None:
                break
    finally:
        conn.close()
    assert hb is not None and att is not None, "no HEARTBEAT/ATTITUDE after the kill"
    assert hb.base_mode & 128, "disarmed: it fell or landed instead of holding"
    assert hb.custom_mode == GUIDED_NOGPS
    assert math.degrees(max(abs(att.roll), abs(att.pitch))) < 5.0
