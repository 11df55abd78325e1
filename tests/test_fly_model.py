"""The PF-MPC over MAVLink against its own model as the vehicle: isolates the link.

A minimal lockstep vehicle (a thread of this test) whose truth is ``offboard.model.dynamics`` with
the paper's noise, exactly as ``offboard simulate`` flies it, but reached through UDP, the
session, the tlog and ``offboard fly``. If this reaches and the stub flight does not, the
difference is between the stub's physics and the controller's model, not in the link.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

from offboard.config import Config
from offboard.demo import free_udp_port
from offboard.link import convert
from offboard.model import dynamics


class ModelVehicle(threading.Thread):
    """PX4-like enough for fly: heartbeat, ACKs, modes, arming; lockstep telemetry at 100 Hz."""

    def __init__(self, port: int, seed: int) -> None:
        super().__init__(daemon=True)
        self.cfg = Config()
        self.rng = np.random.default_rng(seed)
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=1, source_component=1
        )
        self.mode = convert.px4_custom_mode(4, 3)
        self.armed = False
        self.x = dynamics.hover_state(np.zeros(3))
        self.t_ms = 0
        self.stop = threading.Event()

    def _heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(2, 12, 1 | (128 if self.armed else 0), self.mode, 4, 3)

    def _telemetry(self) -> None:
        eta = self.rng.standard_normal(6) * np.sqrt(self.cfg.noise.measurement_var)
        s = self.x[0]
        self.conn.mav.attitude_send(self.t_ms, *(s[6:9] + eta[3:]), *s[9:12])
        self.conn.mav.local_position_ned_send(self.t_ms, *(s[:3] + eta[:3]), *s[3:6])

    def run(self) -> None:
        v, dt = self.cfg.vehicle, self.cfg.dt_s
        xi_std = np.sqrt(np.asarray(self.cfg.noise.process_var))
        last_hb = last_tx = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now - last_hb > 0.1:
                last_hb = now
                self._heartbeat()
            m = self.conn.recv_match(blocking=True, timeout=0.01)
            if m is None:
                if now - last_tx > 0.05:  # nobody answers (handshake): free-run
                    last_tx = now
                    self.t_ms += 10
                    self._telemetry()
                continue
            if m.get_type() == "COMMAND_LONG":
                if m.command == 176:
                    self.mode = convert.px4_custom_mode(int(m.param2), int(m.param3))
                elif m.command == 400:
                    self.armed = m.param1 == 1
                self.conn.mav.command_ack_send(m.command, 0, 0, 0, 245, 191)
                self._heartbeat()
            elif (
                m.get_type() == "SET_ATTITUDE_TARGET"
                and m.type_mask == 128
                and m.time_boot_ms == self.t_ms
            ):
                if self.armed and convert.px4_mode(self.mode)[0] == 6:
                    u = np.array([[m.thrust, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate]])
                    xi = (self.rng.standard_normal(6) * xi_std)[None, :]
                    self.x = dynamics.step(self.x, u, v, dt, xi)
                self.t_ms += 10
                self._telemetry()
                last_tx = time.monotonic()


def test_pf_mpc_over_mavlink_reaches_against_its_own_model(tmp_path):
    port = free_udp_port()
    vehicle = ModelVehicle(port, seed=1)
    vehicle.start()
    try:
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "offboard",
                "fly",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--target",
                "20,0,-5",
                "--lockstep",  # the vehicle waits for each answer: timers on its clock
                "--duration",
                "14",
                "--seed",
                "1",
                "--log",
                str(tmp_path / "log"),
                "--json",
                str(tmp_path / "s.json"),
            ],
            capture_output=True,
            text=True,
            timeout=300,
            env={**os.environ, "MAVLINK20": "1"},
        )
    finally:
        vehicle.stop.set()
        vehicle.join(5)
    assert out.returncode == 0, out.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["reached"] is True, s
    assert s["deadline_misses"] == 0 and s["nan_commands"] == 0
