"""A vehicle killed (kill -9) just after the setpoint stream starts: ``offboard fly`` gives a
named reason within 5 s and exits, in lockstep and in real time (issue 12, item 2).

The bound is the session's silence deadline (silent_timeout_s, 3 s) plus, in lockstep, the clock's
patience before the wall drives it (2 s, counted in full once spent); it is a behaviour of the
timers, not a speed figure, so it is measured to the line that names the reason. What comes after
that line is the interpreter's teardown (numba, llvmlite, numpy finalisation and a GC pass), which
is not a timer: 0.6 s on this 2-core machine when quiet, 2.3-4.3 s with two busy loops beside the
test (10 of 10 real-time runs ended 5.3-7.3 s after the kill, the reason always at 3.0 s).
"""

from __future__ import annotations

import time

import pytest
from test_fly_e2e import Stub, fly, free_udp_port, summary

EXIT_WITHIN_S = 5.0


@pytest.mark.parametrize(
    "lockstep",
    [pytest.param(True, id="lockstep"), pytest.param(False, id="realtime", marks=pytest.mark.slow)],
)
def test_vehicle_killed_after_streaming_starts_ends_fly_with_a_reason(tmp_path, lockstep):
    port = free_udp_port()
    extra = ["--lockstep"] if lockstep else []
    stub = Stub(port, *extra)
    f = fly(port, tmp_path, *extra)
    try:
        f.wait_for(r"streaming setpoints", 60)
        time.sleep(0.3)
        stub.p.kill()
        killed = time.monotonic()
        f.wait_for(r"went silent|telemetry lost", 60)
        took_s = time.monotonic() - killed
        code = f.wait(60)
    finally:
        stub.stop()
        f.stop()
    assert code in (4, 5), (code, f.stdout, f.stderr)
    assert took_s < EXIT_WITHIN_S, (took_s, f.stdout, f.stderr)
    s = summary(tmp_path)
    reason = s["reason"] or ""
    assert "went silent" in reason or "telemetry lost" in reason, s
    assert "Traceback" not in f.stderr
