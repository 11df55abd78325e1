"""A third-party client that follows the MAVLink spec the way common SDKs do. Plain pymavlink,
no project imports (it must not share the project's assumptions).

    python spec_client.py --connect udpin:127.0.0.1:PORT --autopilot px4|ardupilot --json OUT

Heartbeat at 1 Hz as an onboard component; REQUEST_MESSAGE(AUTOPILOT_VERSION) with NaN unused
params; the full parameter list; SET_MESSAGE_INTERVAL; the offboard mode by DO_SET_MODE (PX4
OFFBOARD after a setpoint stream, ArduPilot GUIDED_NOGPS); arming with NaN unused params; a
climb under SET_ATTITUDE_TARGET at 20 Hz; land; disarm after landing. Every command is sent up
to 3 times, 1 s apart, until its COMMAND_ACK. Writes what it saw as JSON; exit 0 when every
step worked, 1 otherwise (the JSON says which).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

NAN = float("nan")


class SpecClient:
    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=42, source_component=191)
        self.mav = self.conn.mav
        self.m = mavutil.mavlink
        self.last_hb = 0.0
        self.seen: dict[str, int] = {}
        self.texts: list[str] = []
        self.vehicle = None
        self.autopilot = None
        self.custom_mode = None
        self.armed = False
        self.landed_state = None
        self.z = None

    def pump(self, seconds: float = 0.0, want: str | None = None, pred=None):
        """Read for up to seconds; heartbeat at 1 Hz; return the first `want` matching pred."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now - self.last_hb >= 1.0:
                self.last_hb = now
                self.mav.heartbeat_send(
                    self.m.MAV_TYPE_ONBOARD_CONTROLLER, self.m.MAV_AUTOPILOT_INVALID, 0, 0, 0
                )
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.05, end - now)))
            if msg is not None and msg.get_type() != "BAD_DATA":
                t = msg.get_type()
                self.seen[t] = self.seen.get(t, 0) + 1
                self._note(msg)
                if want is not None and t == want and (pred is None or pred(msg)):
                    return msg
            if time.monotonic() >= end:
                return None

    def _note(self, msg) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.vehicle = (msg.get_srcSystem(), msg.get_srcComponent())
            self.autopilot = msg.autopilot
            self.custom_mode = msg.custom_mode
            self.armed = bool(msg.base_mode & self.m.MAV_MODE_FLAG_SAFETY_ARMED)
        elif t == "STATUSTEXT":
            self.texts.append(msg.text)
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif t == "LOCAL_POSITION_NED":
            self.z = msg.z

    def command(self, command: int, *params: float) -> int | None:
        p = list(params) + [NAN] * (7 - len(params))
        sysid, compid = self.vehicle
        for attempt in range(3):
            self.mav.command_long_send(sysid, compid, command, attempt, *p)
            ack = self.pump(1.0, "COMMAND_ACK", lambda a: a.command == command)
            if ack is not None:
                return int(ack.result)
        return None

    def setpoint(self, thrust: float) -> None:
        sysid, compid = self.vehicle
        self.mav.set_attitude_target_send(0, sysid, compid, 128, [1, 0, 0, 0], 0, 0, 0, thrust)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4")
    ap.add_argument("--json", required=True)
    ap.add_argument("--climb-s", type=float, default=3.0)
    args = ap.parse_args()
    c = SpecClient(args.connect)
    m = c.m
    report: dict = {"steps": {}}
    steps = report["steps"]

    def done(ok: bool) -> int:
        report.update(seen=c.seen, texts=c.texts)
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(report, f, indent=2)
        return 0 if ok else 1

    if c.pump(10.0, "HEARTBEAT", lambda h: h.get_srcComponent() == 1) is None:
        steps["heartbeat"] = False
        return done(False)
    steps["heartbeat"] = True
    report["autopilot"] = c.autopilot
    # AUTOPILOT_VERSION by REQUEST_MESSAGE, unused params NaN
    r = c.command(m.MAV_CMD_REQUEST_MESSAGE, float(m.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    ver = c.pump(2.0, "AUTOPILOT_VERSION") if r == 0 else None
    steps["autopilot_version"] = ver is not None
    report["capabilities"] = ver.capabilities if ver is not None else 0
    # the whole parameter list
    c.mav.param_request_list_send(*c.vehicle)
    params: dict[str, float] = {}
    count = None
    end = time.monotonic() + 5.0
    while time.monotonic() < end and (count is None or len(params) < count):
        pv = c.pump(0.5, "PARAM_VALUE")
        if pv is not None:
            count = pv.param_count
            params[pv.param_id] = pv.param_value
    steps["params"] = count is not None and len(params) == count
    report["params"] = params
    # telemetry rates
    r1 = c.command(
        m.MAV_CMD_SET_MESSAGE_INTERVAL, float(m.MAVLINK_MSG_ID_LOCAL_POSITION_NED), 20_000
    )
    r2 = c.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, float(m.MAVLINK_MSG_ID_ATTITUDE), 20_000)
    steps["intervals"] = (r1, r2) == (0, 0)
    # offboard mode: PX4 needs a setpoint stream first
    hover = params.get("MPC_THR_HOVER", params.get("MOT_THST_HOVER", 0.5))
    climb = 0.75 if args.autopilot == "ardupilot" else min(1.0, hover + 0.1)
    hold = 0.5 if args.autopilot == "ardupilot" else hover
    for _ in range(30):
        c.setpoint(hold)
        c.pump(0.05)
    if args.autopilot == "px4":
        r = c.command(m.MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0)  # custom, OFFBOARD
    else:
        r = c.command(m.MAV_CMD_DO_SET_MODE, 1.0, 20.0)  # custom, GUIDED_NOGPS
    steps["mode"] = r == 0
    report["mode_result"] = r
    r = c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    steps["arm"] = r == 0
    report["arm_result"] = r
    if r != 0:
        return done(False)
    # a climb under SET_ATTITUDE_TARGET at 20 Hz
    t_end = time.monotonic() + args.climb_s
    while time.monotonic() < t_end:
        c.setpoint(climb)
        c.pump(0.05)
    report["climbed_to_z_m"] = c.z
    steps["climb"] = c.z is not None and c.z < -0.5
    # land, then disarm once landed (the vehicle may disarm by itself first)
    r = c.command(m.MAV_CMD_NAV_LAND)
    steps["land"] = r == 0
    end = time.monotonic() + 60.0
    while time.monotonic() < end and c.landed_state != m.MAV_LANDED_STATE_ON_GROUND:
        c.pump(0.2)
    r = c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    c.pump(1.5)
    steps["disarm"] = r == 0 and not c.armed
    # PING: same seq and time back, addressed to us
    c.mav.ping_send(987654321, 7, 0, 0)
    pong = c.pump(2.0, "PING", lambda p: p.target_system == 42)
    steps["ping"] = pong is not None and (pong.seq, pong.time_usec) == (7, 987654321)
    return done(all(steps.values()) and not math.isnan(report.get("climbed_to_z_m") or 0.0))


if __name__ == "__main__":
    sys.exit(main())
