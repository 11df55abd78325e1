"""A slow controller step (issue 12, item 5): in real time, measured before OFFBOARD and refused
when its p99 is over the control period (exit 2, the figure in the error); a step that overruns
in flight does not stop the setpoint stream (the keep-alive resends the last command at >= 20
Hz). In lockstep (issue 23, item 6) the vehicle waits for the controller: a slow step flies,
``offboard fly --lockstep`` and ``offboard demo`` alike.
"""

from __future__ import annotations

import io
import itertools
import time

import pytest
from cli_helpers import offboard
from test_fly_e2e import Stub, free_udp_port, sent_setpoint_times
from test_fly_loop import Cascade

from offboard.config import Config
from offboard.fly import EXIT_TOO_SLOW, FlyOptions, Output, fly

MAX_GAP_S = 0.05  # 20 Hz: the stream is not quieter than this (keep-alive after 25 ms)
OVERRUN_S = 0.3  # what every 25th step of Overrunning takes
# A loaded machine (this one: load average 11 on 2 cores) delays a pass of the loop by up to
# ~0.1 s now and then, overruns or not (measured: 59 ms with a fast controller); a stream that
# waited for the step would show gaps of OVERRUN_S. So: no gap of half an overrun, and 99 % of
# the gaps within MAX_GAP_S.
LOAD_GAP_S = OVERRUN_S / 2


class Overrunning(Cascade):
    """Flies like Cascade, but every 25th step takes OVERRUN_S (30 control periods); the copy timed
    before OFFBOARD is a plain, fast Cascade, so the flight is accepted and the overruns come in
    flight."""

    def __deepcopy__(self, memo):
        return _fast_copy(self)

    def update(self, obs):
        cmd = super().update(obs)
        if self.steps % 25 == 0:
            time.sleep(OVERRUN_S)
        return cmd


def _fast_copy(c: Cascade) -> Cascade:
    fast = Cascade.__new__(Cascade)
    fast.__dict__.update(c.__dict__)
    return fast


class CpuHeavy(Cascade):
    """Every step burns 25 ms of CPU (2.5 control periods): too slow to fly at 100 Hz."""

    def update(self, obs):
        end = time.thread_time() + 0.025
        while time.thread_time() < end:
            pass
        return super().update(obs)


def _fly(tmp_path, port, factory, **kw):
    opts = FlyOptions(
        cfg=Config(),
        url=f"udpin:127.0.0.1:{port}",
        target_ned_m=(3.0, 0.0, -2.0),
        log_dir=tmp_path / "log",
        connect_timeout_s=30.0,
        controller_factory=factory,
        **kw,
    )
    out, err = io.StringIO(), io.StringIO()
    result = fly(opts, Output(1, out, err))
    return result, out.getvalue(), err.getvalue()


@pytest.mark.slow  # real time: the stub free-runs on the wall clock
def test_overrunning_steps_do_not_stop_the_setpoint_stream(tmp_path):
    port = free_udp_port()
    stub = Stub(port)  # real time: the vehicle's offboard-loss failsafe is live
    try:
        result, out, err = _fly(tmp_path, port, Overrunning, duration_s=4.0)
    finally:
        stub.stop()
    s = result.summary
    assert result.exit_code == 0, (out, err)
    assert s["failsafe"] is None and s["steps"] > 50
    assert s["keepalive_resends"] > 0  # the stream went on while a step was running
    times = sent_setpoint_times(tmp_path / "log" / "offboard.tlog")
    assert len(times) > 300
    # from the first sent setpoint to the last (the whole stream, the overruns included)
    gaps = sorted(b - a for a, b in itertools.pairwise(times))
    assert s["controller_step_ms"]["p99"] >= 0.9 * OVERRUN_S * 1e3  # the overruns did happen
    assert gaps[-1] < LOAD_GAP_S, gaps[-5:]
    assert gaps[int(0.99 * len(gaps))] < MAX_GAP_S, gaps[-5:]
    assert "Traceback" not in err


def test_a_controller_slower_than_the_control_period_is_refused_before_offboard(tmp_path):
    port = free_udp_port()
    stub = Stub(port)  # real time: the vehicle does not wait for a late answer
    try:
        result, out, err = _fly(tmp_path, port, CpuHeavy)
    finally:
        stub.stop()
    assert result.exit_code == EXIT_TOO_SLOW == 2, (out, err)
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1, err  # one line
    assert "p99" in errors[0] and "more than the control period 10.0 ms" in errors[0]
    assert "armed:" not in out and "OFFBOARD" not in out  # never asked
    w = result.summary["warmup_step_ms"]
    assert w["p99"] > 10.0 and w["cpu_p99"] > 10.0
    assert result.summary["steps"] == 0
    assert "Traceback" not in err


def test_lockstep_flies_a_controller_slower_than_the_control_period(tmp_path):
    """The vehicle waits for each answer: nothing is timed before OFFBOARD, nothing refused."""
    port = free_udp_port()
    stub = Stub(port, "--lockstep")
    try:
        result, out, err = _fly(tmp_path, port, CpuHeavy, lockstep=True, duration_s=1.0)
    finally:
        stub.stop()
    s = result.summary
    assert result.exit_code == 0, (out, err)
    assert "error:" not in err and "control period" not in err
    assert s["warmup_step_ms"] is None  # not timed
    assert s["steps"] >= 90  # 1 s at 100 Hz
    assert s["controller_step_ms"]["p50"] > 20.0  # every step took 2.5 control periods
    assert s["deadline_misses"] == 0  # on the vehicle's clock, which waited
    assert "Traceback" not in err


def _slow_demo(monkeypatch, capsys, tmp_path, *flags):
    monkeypatch.setattr("offboard.controller.make_controller", CpuHeavy)  # the demo's build
    return offboard(capsys, "demo", "--duration", "1", "--log", str(tmp_path / "d"), *flags)


def test_the_demo_in_lockstep_never_refuses_for_speed(monkeypatch, capsys, tmp_path):
    r = _slow_demo(monkeypatch, capsys, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "control period" not in r.stderr and "error:" not in r.stderr


def test_the_demo_in_real_time_refuses_a_slow_step_in_one_line(monkeypatch, capsys, tmp_path):
    r = _slow_demo(monkeypatch, capsys, tmp_path, "--no-lockstep")
    assert r.returncode == EXIT_TOO_SLOW, r.stderr
    errors = [line for line in r.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and "more than the control period" in errors[0], r.stderr
    assert "Traceback" not in r.stderr
