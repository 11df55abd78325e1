"""A lockstep stub whose controller is gone pauses its clock instead of free-running forever,
and a controller that comes back finds it in lockstep again (issue 13, item 6)."""

from __future__ import annotations

import time

from stub_helpers import Client, fly_lockstep, mav, stub_thread


def _hover(t_ms: int, msg: object, c: Client) -> tuple[float, tuple[float, float, float]]:
    return 0.0, (0.0, 0.0, 0.0)


def _wait_for(pred, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_lockstep_stub_pauses_when_the_controller_is_gone_and_resumes_for_the_next() -> None:
    lines: list[str] = []
    with stub_thread(
        "--lockstep", "--lockstep-timeout-s", "0.05", "--lockstep-pause-s", "0.5"
    ) as srv:
        srv.on_line = lines.append
        c = Client(srv.local_address[1])
        last_ms = fly_lockstep(c, _hover, until_ms=300)
        assert srv.stats.lockstep_pauses == 0
        # gone: no answer; the clock free-runs (after 0.05 s) for 0.5 s of vehicle time, then stops
        assert _wait_for(lambda: srv.clock.paused, timeout_s=10.0)
        paused_us = srv.vehicle.t_us
        assert 0.5 <= paused_us / 1e6 - last_ms / 1e3 <= 0.55
        time.sleep(1.5)  # a HEARTBEAT a wall second goes on, and it resumes nothing
        assert srv.vehicle.t_us == paused_us and srv.clock.paused
        assert srv.stats.lockstep_pauses == 1 and srv.stats.lockstep_fallbacks == 1
        assert len(lines) == 1 and "controller is gone" in lines[0], lines
        hb = c.wait_heartbeat(timeout=3.0)
        assert hb is not None  # still there for the next controller
        # the next controller: its first command resumes lockstep; its setpoints drive the clock
        assert c.command(mav.MAV_CMD_REQUEST_MESSAGE, 148.0) is not None
        c2_last = fly_lockstep(c, _hover, until_ms=paused_us // 1000 + 200)
        assert c2_last >= paused_us // 1000 + 200
        assert not srv.clock.paused and not srv.clock.free_run
        assert srv.stats.lockstep_pauses == 1
