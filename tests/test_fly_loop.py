"""The live loop itself (in process), with a simple known-good controller against the stub.

This separates the link from the PF-MPC core: if these pass and the end-to-end flights do not,
look at the controller; if these fail, look at fly/session/connection.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from test_fly_e2e import Stub, free_udp_port

from offboard.config import Config
from offboard.fly import FlyOptions, Output, deadline_misses, fly
from offboard.interfaces import Command, Observation


class Cascade:
    """Position PD -> tilt and thrust -> body-rate P: enough to fly the stub to a target."""

    def __init__(self, cfg: Config, target: np.ndarray, seed: int) -> None:
        self.v = cfg.vehicle
        self.target = np.asarray(target, dtype=float)
        self.steps = 0

    def hover_command(self, t_s: float) -> Command:
        return Command(t_s, self.v.hover_thrust, np.zeros(3))

    def update(self, obs: Observation) -> Command:
        self.steps += 1
        vel = obs.vel_ned_m_s if obs.vel_ned_m_s is not None else np.zeros(3)
        drag = np.asarray(self.v.drag_n_s_m) / self.v.mass_kg
        a = 2.0 * (self.target - obs.pos_ned_m) - 2.0 * vel + drag * vel
        a = np.clip(a, -4.0, 4.0)
        f = a - np.array([0.0, 0.0, self.v.gravity_m_s2])  # specific force, NED
        thrust_n = self.v.mass_kg * float(np.linalg.norm(f))
        roll_d = math.asin(np.clip(self.v.mass_kg * f[1] / thrust_n, -0.5, 0.5))
        pitch_d = float(np.clip(math.atan2(-f[0], -f[2]), -0.5, 0.5))
        e = obs.euler_rad if obs.euler_rad is not None else np.zeros(3)
        rates = 6.0 * np.array([roll_d - e[0], pitch_d - e[1], -e[2]])
        return Command(obs.t_s, thrust_n / self.v.max_thrust_n, rates)


def _fly(tmp_path: Path, port: int, **kw) -> tuple:
    opts = FlyOptions(
        cfg=Config(),
        url=f"udpin:127.0.0.1:{port}",
        target_ned_m=(6.0, 0.0, -3.0),
        log_dir=tmp_path / "log",
        connect_timeout_s=30.0,
        controller_factory=Cascade,
        **kw,
    )
    out, err = io.StringIO(), io.StringIO()
    result = fly(opts, Output(1, out, err))
    return result, out.getvalue(), err.getvalue()


@pytest.mark.parametrize(
    "stub_args",
    [
        pytest.param(["--lockstep"], id="lockstep"),
        pytest.param([], id="realtime", marks=pytest.mark.slow),  # real time
        pytest.param(["--drop", "0.2", "--latency-ms", "30"], id="lossy", marks=pytest.mark.slow),
    ],
)
def test_loop_flies_a_simple_controller_to_the_target(tmp_path, stub_args):
    lockstep = "--lockstep" in stub_args
    port = free_udp_port()
    stub = Stub(port, *stub_args)
    try:
        # lockstep on both sides: a real-time loop against a lockstep stub lets the keep-alive
        # answer for a step still running (the stub then steps on), which a loaded machine turns
        # into skipped samples and deadline misses
        result, out, err = _fly(tmp_path, port, duration_s=8.0, lockstep=lockstep)
    finally:
        stub.stop()
    s = result.summary
    assert result.exit_code == 0, err
    assert s["reached"], (s, out, err)
    assert s["steps"] > 300 and s["nan_commands"] == 0
    assert s["commands_sent"] >= s["steps"]
    if lockstep:
        assert s["deadline_misses"] == 0 and s["skipped_samples"] == 0
    assert "Traceback" not in err


def test_controller_exceptions_and_nans_are_never_sent(tmp_path):
    class Broken(Cascade):
        def update(self, obs):
            self.steps += 1
            if self.steps % 3 == 0:
                raise RuntimeError("boom")
            return Command(
                obs.t_s, float("nan") if self.steps % 3 == 1 else 2.0, np.array([9.0, 0.0, 0.0])
            )

    port = free_udp_port()
    stub = Stub(port, "--lockstep")
    try:
        opts = FlyOptions(
            cfg=Config(),
            url=f"udpin:127.0.0.1:{port}",
            log_dir=tmp_path / "log",
            connect_timeout_s=30.0,
            controller_factory=Broken,
            duration_s=0.5,
        )
        result = fly(opts, Output(0, io.StringIO(), io.StringIO()))
    finally:
        stub.stop()
    s = result.summary
    assert s["steps"] > 10
    assert s["nan_commands"] >= s["steps"] * 2 // 3 - 1
    assert 0.0 <= s["min_thrust"] and s["max_thrust"] <= 1.0


def test_deadline_misses_counts_unanswered_periods():
    assert deadline_misses([], 0.01) == 0
    assert deadline_misses([1.00, 1.01, 1.02], 0.01) == 0
    assert deadline_misses([1.00, 1.03, 1.04], 0.01) == 2


def test_land_at_the_end_lands_and_disarms(tmp_path):
    port = free_udp_port()
    stub = Stub(port, "--lockstep")
    try:
        opts = FlyOptions(
            cfg=Config(),
            url=f"udpin:127.0.0.1:{port}",
            target_ned_m=(0.0, 0.0, -1.0),
            log_dir=tmp_path / "log",
            connect_timeout_s=30.0,
            controller_factory=Cascade,
            duration_s=2.0,
            land=True,
        )
        out = io.StringIO()
        result = fly(opts, Output(1, out, io.StringIO()))
    finally:
        stub.stop()
    assert result.exit_code == 0, out.getvalue()
    assert "landing (AUTO.LAND)" in out.getvalue()
    assert "landed and disarmed" in out.getvalue()
