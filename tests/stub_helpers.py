"""Shared helpers for the stub vehicle tests: launch the stub, a pymavlink client over UDP."""

from __future__ import annotations

import contextlib
import csv
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

from sitl_stub.__main__ import build_parser, options_from_args
from sitl_stub.server import Server

mav = mavutil.mavlink

OFFBOARD = 6 << 16
LOITER = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)


@contextlib.contextmanager
def stub_thread(*argv: str) -> Iterator[Server]:
    """The stub in this process on a thread, listening on a free loopback port."""
    args = build_parser().parse_args(["--connect", "udpin:127.0.0.1:0", *argv])
    vopts, sopts = options_from_args(args)
    server = Server(vopts, sopts)
    thread = threading.Thread(target=server.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.stop()
        thread.join(10)
        assert not thread.is_alive(), "stub thread did not stop"


class StubProcess:
    """The stub as a subprocess (``python -m sitl_stub``) on a free loopback port."""

    def __init__(self, *argv: str) -> None:
        cmd = [sys.executable, "-m", "sitl_stub", "--connect", "udpin:127.0.0.1:0", *argv]
        self.proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
        assert self.proc.stderr is not None
        self.first_line = self.proc.stderr.readline()
        m = re.search(r"listening on udp ([\d.]+):(\d+)", self.first_line)
        if m is None:
            self.proc.kill()
            raise AssertionError(f"unexpected start-up line: {self.first_line!r}")
        self.port = int(m.group(2))

    def terminate(self, timeout: float = 20.0) -> tuple[int, str]:
        """SIGTERM, wait -> (exit code, rest of stderr)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.wait(timeout)

    def wait(self, timeout: float = 60.0) -> tuple[int, str]:
        try:
            _, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
            raise
        return self.proc.returncode, err

    def __enter__(self) -> StubProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


class Client:
    """A ground-station / offboard program written with pymavlink, over loopback UDP."""

    def __init__(self, port: int, key: bytes | None = None, sysid: int = 255, compid: int = 190):
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}",
            source_system=sysid,
            source_component=compid,
            dialect="common",
        )
        self.mav = self.conn.mav
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)

    def close(self) -> None:
        self.conn.close()

    def raw(self, data: bytes) -> None:
        self.conn.write(data)

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, types: str | list[str] | None = None, timeout: float = 3.0) -> Any:
        return self.conn.recv_match(type=types, blocking=True, timeout=timeout)

    def wait_heartbeat(
        self, timeout: float = 5.0, pred: Callable[[Any], bool] | None = None
    ) -> Any:
        """The first vehicle HEARTBEAT (from sysid 1) that satisfies pred."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv("HEARTBEAT", timeout=max(0.01, end - time.monotonic()))
            if m is not None and m.get_srcSystem() == 1 and (pred is None or pred(m)):
                return m
        return None

    def command(
        self,
        command: int,
        *params: float,
        timeout: float = 1.0,
        retries: int = 3,
        target: tuple[int, int] = (1, 1),
    ) -> int | None:
        """COMMAND_LONG; -> the COMMAND_ACK result (None if no ACK after the retries)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        for attempt in range(retries):
            self.mav.command_long_send(target[0], target[1], command, attempt, *p)
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                m = self.recv("COMMAND_ACK", timeout=max(0.01, end - time.monotonic()))
                if m is not None and m.command == command:
                    return int(m.result)
        return None

    def setpoint(
        self,
        thrust: float,
        rates: tuple[float, float, float] = (0.0, 0.0, 0.0),
        t_ms: int = 0,
        mask: int = 128,
        q: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0),
        target: tuple[int, int] = (1, 1),
    ) -> None:
        self.mav.set_attitude_target_send(t_ms, target[0], target[1], mask, list(q), *rates, thrust)

    def arm(self, arm: bool = True, force: bool = False, **kw: Any) -> int | None:
        return self.command(
            mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, 21196.0 if force else 0.0, **kw
        )

    def set_mode(self, main: int, sub: int = 0) -> int | None:
        return self.command(mav.MAV_CMD_DO_SET_MODE, 1.0, float(main), float(sub))


Policy = Callable[[int, Any, Client], "tuple[float, tuple[float, float, float]] | None"]


def fly_lockstep(
    client: Client,
    policy: Policy,
    until_ms: int,
    timeout_s: float = 60.0,
    on_message: Callable[[Any], None] | None = None,
    end_when_quiet: bool = False,
) -> int:
    """Answer every LOCAL_POSITION_NED with policy(t_ms, msg, client) -> (thrust, rates).

    The setpoint carries the telemetry's time_boot_ms. Stops after answering until_ms, when
    policy returns None, or (end_when_quiet) when the vehicle has gone quiet for 1 s (it ended
    its --duration). Returns the time_boot_ms of the last answered frame.
    """
    client.heartbeat()
    end = time.monotonic() + timeout_s
    last = -1
    while time.monotonic() < end:
        m = client.recv(None, timeout=1.0 if end_when_quiet else 2.0)
        if m is None:
            if end_when_quiet and last >= 0:
                return last
            continue
        if on_message is not None:
            on_message(m)
        if m.get_type() != "LOCAL_POSITION_NED" or m.get_srcSystem() != 1:
            continue
        if m.time_boot_ms <= last:
            continue  # a duplicate
        out = policy(m.time_boot_ms, m, client)
        if out is None:
            return last
        thrust, rates = out
        client.setpoint(thrust, rates, t_ms=m.time_boot_ms)
        last = m.time_boot_ms
        if last >= until_ms:
            return last
    raise AssertionError(f"lockstep flight timed out at t = {last} ms")


def takeoff_policy(
    climb_thrust: float,
    climb_until_ms: int,
    then_thrust: float,
    arm_at_ms: int = 100,
    offboard_at_ms: int = 200,
) -> Policy:
    """Stream from t = 0; arm at arm_at_ms; OFFBOARD at offboard_at_ms; climb; then hold thrust."""
    state = {"armed": False, "offboard": False}

    def policy(t_ms: int, msg: Any, c: Client) -> tuple[float, tuple[float, float, float]]:
        # A short retry: in lockstep the vehicle waits (up to its lockstep timeout) for our
        # setpoint while we wait for the ACK, so a lost command must be resent before that.
        if t_ms >= arm_at_ms and not state["armed"]:
            result = c.arm(timeout=0.15, retries=6)
            assert result == mav.MAV_RESULT_ACCEPTED, f"arm: {result}"
            state["armed"] = True
        if t_ms >= offboard_at_ms and not state["offboard"]:
            result = c.command(mav.MAV_CMD_DO_SET_MODE, 1.0, 6.0, timeout=0.15, retries=6)
            assert result == mav.MAV_RESULT_ACCEPTED, f"offboard: {result}"
            state["offboard"] = True
        if t_ms < offboard_at_ms:
            return 0.0, (0.0, 0.0, 0.0)
        return (climb_thrust if t_ms < climb_until_ms else then_thrust), (0.0, 0.0, 0.0)

    return policy


def read_truth(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))
