"""End to end: ``offboard fly`` / ``offboard demo`` against the stub vehicle, both on loopback.

Every process is a real subprocess talking MAVLink over UDP. Timeouts are generous and the
flights that must reach the target run in lockstep where possible, so a loaded machine makes
the tests slower, not red. Nothing here asserts on speed.
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import offboard

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

from offboard.config import config_from_dict
from offboard.controller import make_controller
from offboard.demo import free_udp_port
from offboard.link import convert
from offboard.link.session import SessionSettings
from offboard.link.tlog import read_flight

pytestmark = pytest.mark.skipif(
    not (Path(__file__).resolve().parents[1] / "sitl_stub" / "__main__.py").exists(),
    reason="the stub vehicle (sitl_stub) is not in this checkout",
)

PY = sys.executable
FLIGHT_TIMEOUT_S = 240.0  # a whole flight on a slow, loaded machine
ENV = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}


class Proc:
    """A subprocess whose stdout and stderr lines are collected while it runs."""

    def __init__(self, args: list[str]) -> None:
        self.p = subprocess.Popen(
            args,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            env=ENV,
        )
        self.lines: queue.Queue[tuple[str, str]] = queue.Queue()
        self.out: list[str] = []
        self.err: list[str] = []
        for name, stream in (("out", self.p.stdout), ("err", self.p.stderr)):
            threading.Thread(target=self._read, args=(name, stream), daemon=True).start()

    def _read(self, name: str, stream) -> None:
        for line in stream:
            (self.out if name == "out" else self.err).append(line)
            self.lines.put((name, line))

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match:
        """The first new line (stdout or stderr) matching pattern; fails after timeout_s."""
        deadline = time.monotonic() + timeout_s
        rx = re.compile(pattern)
        while time.monotonic() < deadline:
            try:
                _, line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    break
                continue
            m = rx.search(line)
            if m:
                return m
        raise AssertionError(
            f"no line matching {pattern!r} in {timeout_s} s; "
            f"stdout: {''.join(self.out)[-2000:]} stderr: "
            f"{''.join(self.err)[-2000:]}"
        )

    def wait(self, timeout_s: float) -> int:
        try:
            return self.p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.p.kill()
            raise AssertionError(
                f"did not end in {timeout_s} s; stdout: {self.stdout[-3000:]}"
                f" stderr: {self.stderr[-3000:]}"
            ) from None

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)

    @property
    def stdout(self) -> str:
        return "".join(self.out)

    @property
    def stderr(self) -> str:
        return "".join(self.err)


class Stub(Proc):
    """The stub vehicle sending to 127.0.0.1:port; ``address`` is where it receives."""

    def __init__(self, port: int, *extra: str) -> None:
        super().__init__([PY, "-m", "sitl_stub", "--connect", f"udpout:127.0.0.1:{port}", *extra])
        m = self.wait_for(r"from udp [\d.]+:(\d+)", 30.0)
        self.address = ("127.0.0.1", int(m.group(1)))


def fly(port: int, tmp: Path, *extra: str) -> Proc:
    return Proc(
        [
            PY,
            "-m",
            "offboard",
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--log",
            str(tmp / "log"),
            "--json",
            str(tmp / "summary.json"),
            "--connect-timeout",
            "30",
            *([] if "--target" in extra else ["--target", "20,0,-5"]),
            *extra,
        ]
    )


def summary(tmp: Path) -> dict:
    return json.loads((tmp / "summary.json").read_text())


def sent_setpoint_times(tlog: Path, type_mask: int | None = None) -> list[float]:
    """When our SET_ATTITUDE_TARGETs (of ``type_mask`` only, when given) were logged."""
    conn = mavutil.mavlink_connection(str(tlog))
    out = []
    while (m := conn.recv_match(type="SET_ATTITUDE_TARGET")) is not None:
        if m.get_srcSystem() == convert.OWN_SYSTEM_ID and type_mask in (None, m.type_mask):
            out.append(m._timestamp)
    return out


SUMMARY_KEYS = {
    "reached",
    "time_to_target_s",
    "final_distance_m",
    "max_thrust",
    "min_thrust",
    "nan_commands",
    "seed",
    "steps",
    "controller_step_ms",
    "commands_sent",
    "loop_latency_ms",
    "deadline_misses",
    "failsafe",
}


# --- the paper's flight in lockstep, through `offboard demo` --------------------------------------


@pytest.fixture(scope="module")
def demo_flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    # 25 s of vehicle time: against the stub (motor lag, PX4-like rate PID and mixer the
    # controller's model does not have) the flight settles later than the 15 s of the headless
    # paper scenario.
    proc = Proc(
        [
            PY,
            "-m",
            "offboard",
            "demo",
            "--seed",
            "1",
            "--duration",
            "25",
            "--log",
            str(tmp / "log"),
            "--json",
            str(tmp / "summary.json"),
            "--plot",
        ]
    )
    code = proc.wait(FLIGHT_TIMEOUT_S)
    return tmp, proc, code


def test_demo_reaches_the_paper_target_in_lockstep(demo_flight):
    tmp, proc, code = demo_flight
    assert code == 0, proc.stderr
    s = summary(tmp)
    assert SUMMARY_KEYS <= s.keys()
    assert s["reached"] is True, s
    assert 0 < s["time_to_target_s"] < 24
    assert s["final_distance_m"] < 0.5
    assert s["failsafe"] is None and s["nan_commands"] == 0 and s["seed"] == 1
    assert 0.0 <= s["min_thrust"] <= s["max_thrust"] <= 1.0
    for key in ("controller_step_ms", "loop_latency_ms"):
        assert set(s[key]) == {"p50", "p99"}
    assert s["deadline_misses"] == 0  # lockstep: every period answered
    # the controller's own counters: a clean lockstep link rejects nothing, resets nothing, and
    # the vehicle takes off from a hover (never held); the 20-particle filter does resample
    assert s["rejected_observations"] == 0 and s["filter_resets"] == 0, s
    assert s["held_resets"] == 0 and 0 < s["filter_resamples"] <= s["steps"], s
    assert 0 <= s["latency_unresponsive_samples"] <= s["steps"], s
    for phase in ("connected", "streaming", "offboard", "armed", "summary"):
        assert re.search(rf"^{phase}", proc.stdout, re.M), proc.stdout
    assert str(tmp / "log") in proc.stdout
    if not _has_matplotlib():
        assert "matplotlib is not installed" in proc.stdout
    else:
        assert (tmp / "log" / "flight.png").stat().st_size > 0
    assert (tmp / "log" / "vehicle.tlog").exists()


def _has_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def test_tlog_readable_by_pymavlink_with_every_command(demo_flight):
    tmp, _, _ = demo_flight
    s = summary(tmp)
    tlog = tmp / "log" / "offboard.tlog"
    conn = mavutil.mavlink_connection(str(tlog))
    ours, theirs = {}, {}
    last_t = 0.0
    while (m := conn.recv_msg()) is not None:
        if m.get_type() == "BAD_DATA":
            continue
        assert m._timestamp >= last_t - 1.0  # wall-clock stamps, in order
        last_t = m._timestamp
        side = ours if m.get_srcSystem() == convert.OWN_SYSTEM_ID else theirs
        side[m.get_type()] = side.get(m.get_type(), 0) + 1
    assert ours["SET_ATTITUDE_TARGET"] == s["commands_sent"]
    assert ours["HEARTBEAT"] >= 1 and ours["COMMAND_LONG"] >= 4 and ours["STATUSTEXT"] == 1
    assert theirs["LOCAL_POSITION_NED"] >= s["steps"]
    assert theirs["COMMAND_ACK"] >= 4 and theirs["HEARTBEAT"] >= 1
    run = json.loads((tmp / "log" / "run.json").read_text())
    assert run["seed"] == 1 and run["target_ned_m"] == [20.0, 0.0, -5.0]
    assert run["config"]["filter"]["particles"] == 20
    dump = shutil.which("mavlogdump.py")
    if dump:
        out = subprocess.run(
            [PY, dump, "--types", "SET_ATTITUDE_TARGET", str(tlog)],
            capture_output=True,
            text=True,
            timeout=120,
            env=ENV,
        )
        assert out.returncode == 0
        assert out.stdout.count("SET_ATTITUDE_TARGET") == s["commands_sent"]


def test_replaying_the_tlog_reproduces_every_command(demo_flight):
    tmp, _, _ = demo_flight
    run = json.loads((tmp / "log" / "run.json").read_text())
    cfg = config_from_dict(run["config"])
    ctrl = make_controller(cfg, np.asarray(run["target_ned_m"]), run["seed"])
    controlled = [s for s in read_flight(tmp / "log" / "offboard.tlog") if s.controlled]
    assert len(controlled) == run["summary"]["steps"]
    for i, sample in enumerate(controlled):
        cmd = ctrl.update(sample.obs)
        final, _ = convert.finalize_command(
            cmd, ctrl.hover_command(sample.obs.t_s), cfg.vehicle.max_rate_rad_s, sample.obs.t_s
        )
        got, want = convert.as_sent(final), sample.recorded
        assert got.thrust == want.thrust and got.t_s == want.t_s, i
        np.testing.assert_array_equal(got.rates_frd_rad_s, want.rates_frd_rad_s, err_msg=str(i))


# --- real time, lossy link ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "link", [[], ["--drop", "0.2", "--latency-ms", "30"]], ids=["clean", "lossy"]
)
def test_reaches_in_real_time(tmp_path, link):
    port = free_udp_port()
    stub = Stub(port, "--seed", "2", *link)
    try:
        f = fly(port, tmp_path, "--duration", "25", "--seed", "2")
        code = f.wait(FLIGHT_TIMEOUT_S)
    finally:
        stub.stop()
    assert code == 0, f.stderr
    s = summary(tmp_path)
    assert s["reached"] is True, s
    assert s["failsafe"] is None


# --- failsafes ------------------------------------------------------------------------------------


def test_vehicle_killed_mid_flight_trips_the_failsafe(tmp_path):
    port = free_udp_port()
    stub = Stub(port, "--lockstep")
    f = fly(port, tmp_path)
    try:
        f.wait_for(r"^armed", 60)
        f.wait_for(r"distance", 60)
        stub.p.kill()
        code = f.wait(60)
    finally:
        stub.stop()
        f.stop()
    assert code == 5, f.stderr
    assert "telemetry lost" in f.stderr
    s = summary(tmp_path)
    assert "telemetry lost" in s["failsafe"]
    assert s["steps"] > 0


def test_third_party_mode_switch_stops_commanding_within_half_a_second(tmp_path):
    port = free_udp_port()
    stub = Stub(port, "--lockstep")
    f = fly(port, tmp_path)
    try:
        f.wait_for(r"^armed", 60)
        f.wait_for(r"distance", 60)
        gcs = mavutil.mavlink_connection(
            f"udpout:{stub.address[0]}:{stub.address[1]}", source_system=250, source_component=190
        )
        # the pilot's ground station asks for AUTO.LOITER (its ACK goes to the stub's peer, us)
        t_switch = time.time()
        gcs.mav.command_long_send(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)
        code = f.wait(60)
    finally:
        stub.stop()
        f.stop()
    assert code == 5, f.stderr
    assert "left OFFBOARD" in f.stderr
    assert "left OFFBOARD (now AUTO.LOITER)" in summary(tmp_path)["failsafe"]
    tlog = tmp_path / "log" / "offboard.tlog"
    # The controller stops at the first HEARTBEAT showing the switch; the level-hover stream
    # ends when a second one, contradiction_confirm_s later, confirms it (a HEARTBEAT alone
    # may be an older one delivered late: test_link_session).
    rates = sent_setpoint_times(tlog, convert.TYPE_MASK_RATES)
    times = sent_setpoint_times(tlog)
    print(f"last command {rates[-1] - t_switch:.3f} s, last setpoint {times[-1] - t_switch:.3f} s")
    assert rates and rates[-1] - t_switch < 0.5, rates[-1] - t_switch
    doubt_s = SessionSettings().contradiction_confirm_s
    assert times[-1] - t_switch < 0.5 + doubt_s, times[-1] - t_switch


def test_ctrl_c_leaves_offboard_and_exits_130(tmp_path):
    port = free_udp_port()
    stub = Stub(port, "--lockstep")
    f = fly(port, tmp_path)  # no --duration: until Ctrl-C
    try:
        f.wait_for(r"distance", 60)
        f.p.send_signal(signal.SIGINT)
        code = f.wait(60)
    finally:
        stub.stop()
        f.stop()
    assert code == 130, f.stderr
    assert re.search(r"^holding \(AUTO.LOITER\)", f.stdout, re.M), f.stdout
    s = summary(tmp_path)
    assert s["steps"] > 0 and s["failsafe"] is None
    conn = mavutil.mavlink_connection(str(tmp_path / "log" / "offboard.tlog"))
    modes = []
    while (m := conn.recv_match(type="COMMAND_LONG")) is not None:
        if m.command == 176:
            modes.append((m.param2, m.param3))
    assert modes[-1] == (4.0, 3.0)  # asked for AUTO.LOITER on the way out


# --- signing --------------------------------------------------------------------------------------


@pytest.fixture()
def keys(tmp_path):
    a, b = tmp_path / "a.key", tmp_path / "b.key"
    a.write_bytes(bytes(range(32)))
    b.write_bytes(bytes(range(1, 33)))
    return a, b


@pytest.mark.parametrize(
    ("stub_key", "fly_key", "words"),
    [
        ("a", "b", "signing keys differ"),
        (None, "a", "does not sign"),
        ("a", None, "signs its packets"),
    ],
)
def test_mismatched_signing_is_refused(tmp_path, keys, stub_key, fly_key, words):
    key = {"a": keys[0], "b": keys[1], None: None}
    port = free_udp_port()
    stub = Stub(port, *(["--signing-key", str(key[stub_key])] if stub_key else []))
    try:
        f = fly(port, tmp_path, *(["--signing-key", str(key[fly_key])] if fly_key else []))
        code = f.wait(90)
    finally:
        stub.stop()
    assert code == 4, f.stderr
    assert words in f.stderr
    assert "Traceback" not in f.stderr


def test_matching_signing_keys_fly(tmp_path):
    port = free_udp_port()
    stub = Stub(port, "--lockstep", "--signing-passphrase", "correct horse")
    try:
        f = fly(port, tmp_path, "--signing-passphrase", "correct horse", "--duration", "1")
        code = f.wait(FLIGHT_TIMEOUT_S)
    finally:
        stub.stop()
    assert code == 0, f.stderr
    s = summary(tmp_path)
    assert s["steps"] > 50 and s["failsafe"] is None


# --- no vehicle, bad input ------------------------------------------------------------------------


def test_no_vehicle_is_a_connect_timeout(tmp_path):
    f = Proc(
        [
            PY,
            "-m",
            "offboard",
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{free_udp_port()}",
            "--target",
            "20,0,-5",
            "--connect-timeout",
            "1",
            "--log",
            str(tmp_path / "log"),
        ]
    )
    assert f.wait(60) == 3
    assert "no heartbeat" in f.stderr and "Traceback" not in f.stderr


@pytest.mark.parametrize(
    "args",
    [
        ["fly", "--target", "1,2"],
        ["fly", "--target", "1,2,nan"],
        ["fly", "--bogus"],
        ["fly", "--connect", "nonsense"],
        ["fly", "--particles", "0"],
        ["fly", "--duration", "-1"],
        ["fly", "--config", "/nonexistent/x.toml"],
        ["fly", "--signing-key", "/nonexistent/key"],
        ["fly", "--seed", "-3"],
        ["demo", "--seed", "x"],
        ["demo", "--duration", "0"],
    ],
)
def test_bad_flags_are_one_line_usage_errors(args, capsys):
    out = offboard(capsys, *args)  # in this process: the parsers refuse before any I/O
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "error" in out.stderr and "Traceback" not in out.stderr
