"""`offboard fly` end to end against the stub's ArduPilot personality (real subprocesses)."""

from __future__ import annotations

import json

from test_fly_e2e import FLIGHT_TIMEOUT_S, Stub, fly, summary

from offboard.demo import free_udp_port


def test_fly_flies_the_ardupilot_personality(tmp_path):
    port = free_udp_port()
    stub = Stub(
        port,
        "--autopilot",
        "ardupilot",
        "--param",
        "GUID_OPTIONS=8",
        "--seed",
        "3",
        "--json",
        str(tmp_path / "vehicle.json"),
    )
    try:
        f = fly(port, tmp_path, "--duration", "12", "--seed", "3", "--land")
        code = f.wait(FLIGHT_TIMEOUT_S)
    finally:
        stub.stop()
    assert code == 0, f.stderr
    said = f.stdout + f.stderr
    assert "offboard: vehicle in GUIDED_NOGPS" in said and "landed and disarmed" in said, said
    s = summary(tmp_path)
    assert s["failsafe"] is None and s["steps"] > 500
    assert s["final_distance_m"] < 10.0, s
    vehicle = json.loads((tmp_path / "vehicle.json").read_text())
    assert vehicle["autopilot"] == "ardupilot" and vehicle["params"]["GUID_OPTIONS"] == 8
    assert vehicle["setpoints_applied"] > 500 and not vehicle["armed"]


def test_fly_refuses_ardupilot_without_guid_options_bit_3(tmp_path):
    port = free_udp_port()
    stub = Stub(port, "--autopilot", "ardupilot", "--json", str(tmp_path / "vehicle.json"))
    try:
        f = fly(port, tmp_path, "--duration", "5")
        code = f.wait(90)
    finally:
        stub.stop()
    assert code == 4, f.stderr
    refusal = [line for line in f.stderr.splitlines() if "bit 3 (value 8) is not set" in line]
    assert refusal and "GUID_OPTIONS is 0" in refusal[-1], f.stderr
    assert "Traceback" not in f.stderr
    vehicle = json.loads((tmp_path / "vehicle.json").read_text())
    assert not vehicle["armed"] and vehicle["setpoints_applied"] == 0
