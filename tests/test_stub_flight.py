"""Flying the stub in lockstep over UDP: hover, climb, offboard-loss failsafe, determinism."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from stub_helpers import (
    LAND,
    LOITER,
    Client,
    StubProcess,
    fly_lockstep,
    read_truth,
    stub_thread,
    takeoff_policy,
)

from offboard.model.params import VehicleParams

HOVER = VehicleParams().hover_thrust


def column(rows: list[dict[str, str]], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


def test_hover_holds_altitude_and_more_thrust_climbs(tmp_path: Path) -> None:
    """Default noise (Sigma_v, Sigma_w): at the hover thrust the altitude stays within 0.2 m
    for 10 s; more thrust climbs, less descends."""

    def policy(t_ms: int, msg: Any, c: Client) -> tuple[float, tuple[float, float, float]]:
        thrust, rates = base(t_ms, msg, c)
        if t_ms >= 13_500:
            thrust = 0.6
        if t_ms >= 14_500:
            thrust = 0.4
        return thrust, rates

    base = takeoff_policy(0.65, 2200, HOVER)
    targets: list[Any] = []

    def keep(m: Any) -> None:
        if m.get_type() == "ATTITUDE_TARGET":
            targets.append(m)

    with stub_thread("--lockstep", "--seed", "11", "--log", str(tmp_path)) as srv:
        c = Client(srv.local_address[1])
        fly_lockstep(c, policy, until_ms=15_500, on_message=keep)
        assert srv.stats.lockstep_fallbacks == 0
    # ATTITUDE_TARGET echoes the applied setpoint (10 Hz)
    assert 140 <= len(targets) <= 160
    assert targets[-1].type_mask == 128 and abs(targets[-1].thrust - 0.4) < 1e-6
    rows = read_truth(tmp_path / "truth.csv")
    t, d = column(rows, "t_s"), column(rows, "pos_d_m")
    assert np.allclose(np.diff(t), 0.01)  # one row per telemetry period
    climb = (t > 0.4) & (t < 2.2)
    assert np.all(np.diff(d[climb]) < 0)  # climbing all the way (d decreasing)
    window = (t >= 3.4) & (t <= 13.4)
    err = np.abs(d[window] - d[window][0])
    assert d[window][0] < -1.0 and err.max() < 0.2, f"hover altitude error {err.max():.3f} m"
    up = (t >= 13.5) & (t < 14.5)
    assert d[up][-1] < d[up][0] - 0.2
    down = t >= 14.6
    assert d[down][-1] > d[down][0] + 0.2
    assert {r["mode"] for r in rows if float(r["t_s"]) > 0.3} == {"OFFBOARD"}


def test_offboard_loss_trips_the_failsafe_on_time(tmp_path: Path) -> None:
    """Lockstep, a controller that stops answering: the failsafe trips 1.0 s (simulated) after
    the last setpoint, shows in HEARTBEAT, holds, then lands and disarms."""
    timeout_s = 1.0
    with stub_thread(
        "--lockstep",
        "--seed",
        "2",
        "--log",
        str(tmp_path),
        "--failsafe-hold-s",
        "0.5",
        "--offboard-loss-timeout",
        str(timeout_s),
        "--lockstep-timeout-s",
        "0.3",
    ) as srv:
        c = Client(srv.local_address[1])
        last_ms = fly_lockstep(c, takeoff_policy(0.7, 1500, HOVER), until_ms=2000)
        hb = c.wait_heartbeat(timeout=10, pred=lambda m: m.custom_mode == LOITER)
        assert hb is not None and hb.system_status == 5  # MAV_STATE_CRITICAL
        assert hb.base_mode & 128
        hb = c.wait_heartbeat(timeout=10, pred=lambda m: m.custom_mode == LAND)
        assert hb is not None
        hb = c.wait_heartbeat(timeout=20, pred=lambda m: not m.base_mode & 128)
        assert hb is not None and hb.custom_mode == LAND and hb.system_status == 3
        assert srv.vehicle.plant.on_ground
        assert srv.summary()["failsafes"] == 1
        time.sleep(0.2)  # a few more truth rows (the stub free-runs in real time now)
    rows = read_truth(tmp_path / "truth.csv")
    t = column(rows, "t_s")
    trip = next(float(r["t_s"]) for r in rows if r["failsafe"] == "hold")
    error_s = trip - last_ms / 1000.0 - timeout_s
    assert abs(error_s) <= 0.1, f"failsafe {error_s:+.3f} s off"
    land = next(float(r["t_s"]) for r in rows if r["failsafe"] == "land")
    assert abs(land - trip - 0.5) <= 0.02
    disarmed = next(float(r["t_s"]) for r in rows if float(r["t_s"]) > trip and r["armed"] == "0")
    vd = column(rows, "vel_d_m_s")[(t > land + 0.8) & (t < disarmed - 0.6)]
    assert vd.size and np.allclose(vd, 0.7, atol=0.15)  # descending at about 0.7 m/s


def _scripted_run(tmp: Path, extra: list[str]) -> list[tuple[Any, ...]]:
    """One lockstep subprocess run with a fixed command script; -> the telemetry received."""
    got: list[tuple[Any, ...]] = []

    def record(m: Any) -> None:
        if m.get_type() in ("LOCAL_POSITION_NED", "ATTITUDE"):
            got.append((m.get_type(), *m.to_dict().values()))

    base = takeoff_policy(0.62, 1500, HOVER, arm_at_ms=50, offboard_at_ms=150)

    def policy(t_ms: int, msg: Any, c: Client) -> tuple[float, tuple[float, float, float]]:
        thrust, _ = base(t_ms, msg, c)
        rates = (0.2 * np.sin(t_ms / 300.0), 0.1, -0.05) if t_ms > 800 else (0.0, 0.0, 0.0)
        return thrust, rates

    with StubProcess("--lockstep", "--duration", "2.5", "--log", str(tmp), *extra) as stub:
        c = Client(stub.port)
        fly_lockstep(c, policy, until_ms=2490, on_message=record, end_when_quiet=True)
        code, err = stub.wait(30)
        assert code == 0, err
        c.close()
    return got


def test_lockstep_is_deterministic(tmp_path: Path) -> None:
    """Same seed and commands: identical truth.csv and telemetry, noise, wind and gusts on."""
    extra = ["--seed", "7", "--wind", "1,-0.5,0", "--gust", "0.5"]
    a = _scripted_run(tmp_path / "a", extra)
    b = _scripted_run(tmp_path / "b", extra)
    truth_a = (tmp_path / "a" / "truth.csv").read_text()
    truth_b = (tmp_path / "b" / "truth.csv").read_text()
    assert truth_a == truth_b
    assert len(truth_a.splitlines()) == 252  # header + t = 0 .. 2.5 s
    assert a == b and len(a) > 400
    # and the seed matters
    c = _scripted_run(tmp_path / "c", ["--seed", "8", "--wind", "1,-0.5,0", "--gust", "0.5"])
    assert (tmp_path / "c" / "truth.csv").read_text() != truth_a
    assert c != a


def test_lockstep_is_deterministic_with_link_faults(tmp_path: Path) -> None:
    """Loss, duplication and latency are seeded and paced by the simulated clock too."""
    extra = ["--seed", "7", "--drop", "0.05", "--duplicate", "0.05", "--latency-ms", "20", "--json"]
    a = _scripted_run(tmp_path / "a", [*extra, str(tmp_path / "a.json")])
    b = _scripted_run(tmp_path / "b", [*extra, str(tmp_path / "b.json")])
    assert (tmp_path / "a" / "truth.csv").read_text() == (tmp_path / "b" / "truth.csv").read_text()
    assert a == b
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["lockstep_fallbacks"] == 0
    for key in ("link_dropped_in", "link_dropped_out", "link_duplicated_in", "link_duplicated_out"):
        assert doc[key] > 0, key
    # Everything but packets_sent is paced by simulated time; before the first setpoint the
    # vehicle heartbeats on the wall clock, so a loaded machine may send one more.
    other = json.loads((tmp_path / "b.json").read_text())
    assert abs(doc.pop("packets_sent") - other.pop("packets_sent")) <= 3
    assert doc == other
