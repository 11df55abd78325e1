"""Against PX4 SITL with SIH (../shared/sitl/px4-sih or $OFFBOARD_SITL_DIR): one boot for the
module, several checks per boot (each boot costs 10-40 s).

Order matters and is the file's: a flight (pid, from the ground to 5,0,-3), its replay, identify
on it, a Ctrl-C in the middle of a flight, and the autopilot's offboard-loss failsafe when our
process dies. Timeouts are bounded; nothing asserts on speed.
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
    pytest.mark.skipif(sitl.skip_reason("px4") is not None, reason=sitl.skip_reason("px4") or ""),
]

OFFBOARD_MAIN = 6  # PX4 main mode OFFBOARD in custom_mode bits 16-23


@pytest.fixture(scope="module")
def px4(tmp_path_factory: pytest.TempPathFactory) -> Iterator[sitl.Px4Sih]:
    work = tmp_path_factory.mktemp("px4-sih")
    vehicle = sitl.Px4Sih(work)
    try:
        vehicle.wait_ready()
        yield vehicle
    finally:
        vehicle.stop()


@pytest.fixture(scope="module")
def flight(px4: sitl.Px4Sih, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One pid flight from the ground to 5,0,-3 for 15 s; its log directory."""
    log = tmp_path_factory.mktemp("px4-flight") / "log"
    code = main([*sitl.fly_args(px4.url, "px4-sih-quadx", "5,0,-3", log, 15), "--quiet"])
    assert code == 0, px4.tail()
    return log


def test_flight_reaches_the_target(flight: Path) -> None:
    s = json.loads((flight / "run.json").read_text())["summary"]
    assert s["autopilot"] == "PX4"
    assert s["reached"], s
    assert s["nan_commands"] == 0
    assert s["final_distance_m"] < 0.5
    # The asked telemetry rate came (within 10 %: a loaded machine drops some packets).
    assert s["telemetry_rate_hz"] > 0.9 * s["telemetry_rate_asked_hz"]
    # The vehicle's hover parameter was read and logged; the flight's own estimate is near.
    run = json.loads((flight / "run.json").read_text())
    assert run["vehicle_hover_param"]["name"] == "MPC_THR_HOVER"
    assert abs(s["hover_thrust_estimate"] - 0.49) < 0.05


def test_replay_reproduces_every_command(flight: Path, tmp_path: Path) -> None:
    sitl.assert_replay_reproduces(flight / "offboard.tlog", tmp_path, 1000)


def test_identify_on_the_flight(flight: Path, tmp_path: Path) -> None:
    js = tmp_path / "fit.json"
    assert main(["identify", str(flight / "offboard.tlog"), "--json", str(js), "--quiet"]) == 0
    p = json.loads(js.read_text())["parameters"]
    assert abs(p["hover_thrust"]["value"] - 0.49) < 0.03  # SIH's measured hold thrust
    for axis in ("tau_roll_s", "tau_pitch_s"):
        assert 0.01 < p[axis]["value"] < 0.2
    assert 0.0 <= p["latency_s"]["value"] < 0.2
    assert 0.5 < p["drag_h_1_s"]["value"] < 1.5  # SIH_KDV 1 N/(m/s) on 1 kg


def test_ctrl_c_leaves_offboard(px4: sitl.Px4Sih, flight: Path, tmp_path: Path) -> None:
    proc = sitl.fly_process(px4.url, "px4-sih-quadx", tmp_path / "log", "0,0,-3")
    try:
        sitl.wait_for_line(proc, "armed: the controller is flying", 60)
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, out
    assert "holding (AUTO.LOITER)" in out, out
    s = json.loads((tmp_path / "log" / "run.json").read_text())["summary"]
    assert s["failsafe"] is None and s["steps"] > 50


def test_autopilot_failsafe_when_our_controller_stops(
    px4: sitl.Px4Sih, flight: Path, tmp_path: Path
) -> None:
    """Our process dies in OFFBOARD (SIGKILL, no way out): PX4 must leave OFFBOARD by itself
    after COM_OF_LOSS_T (1 s), which its HEARTBEAT shows."""
    from pymavlink import mavutil

    proc = sitl.fly_process(px4.url, "px4-sih-quadx", tmp_path / "log", "5,0,-3")
    try:
        sitl.wait_for_line(proc, "armed: the controller is flying", 60)
        time.sleep(2.0)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    killed = time.monotonic()
    conn = mavutil.mavlink_connection(px4.url, source_system=250, source_component=191)
    try:
        modes = []
        while time.monotonic() - killed < 10.0:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if m is None or m.get_srcComponent() != 1:
                continue
            main_mode = (m.custom_mode >> 16) & 0xFF
            modes.append((round(time.monotonic() - killed, 2), main_mode))
            if main_mode != OFFBOARD_MAIN:
                break
    finally:
        conn.close()
    assert modes and modes[-1][1] != OFFBOARD_MAIN, modes
    assert modes[-1][0] < 5.0, modes  # COM_OF_LOSS_T 1 s plus the heartbeat period
