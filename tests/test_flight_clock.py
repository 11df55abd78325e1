"""The session clock: wall time in real time; the vehicle's time in lockstep, wall when silent."""

from __future__ import annotations

import pytest

from offboard.flight.clock import SessionClock


def test_real_time_is_the_wall_clock() -> None:
    c = SessionClock(lockstep=False, wall0_s=100.0)
    c.sample(5.0, 100.2)
    assert c.now(123.4) == 123.4


def test_lockstep_advances_by_vehicle_time_whatever_the_wall_speed() -> None:
    fast, slow = SessionClock(True, 0.0), SessionClock(True, 0.0)
    for k in range(100):  # 100 frames of 10 ms: 0.1 ms of wall each, or 20 ms each
        fast.sample(k * 0.01, k * 0.0001)
        slow.sample(k * 0.01, k * 0.02)
    assert fast.now(99 * 0.0001) == pytest.approx(0.99)
    assert slow.now(99 * 0.02) == pytest.approx(0.99)


def test_lockstep_follows_the_wall_when_the_vehicle_is_silent() -> None:
    c = SessionClock(True, 0.0, stall_s=0.25)
    assert c.now(0.2) == 0.0  # before any sample, within the stall allowance
    assert c.now(0.25) == 0.0  # the allowance itself
    assert c.now(10.25) == pytest.approx(10.25)  # a silent vehicle still times out, in full
    c.sample(0.0, 1.0)
    c.sample(0.01, 1.001)
    assert c.now(1.1) == pytest.approx(1.01)  # 1.0 of wall before the first sample + 0.01
    assert c.now(1.2) == pytest.approx(1.01)  # within the allowance: the vehicle's clock
    assert c.now(3.001) == pytest.approx(1.01 + 2.0)  # stalled: the whole silence counts


@pytest.mark.parametrize("t_next", [1e6, 4294967.295, -3.0, 0.01, float("nan")])
def test_a_jump_or_a_step_back_does_not_move_the_timers(t_next: float) -> None:
    c = SessionClock(True, 0.0)
    c.sample(0.01, 0.0)
    c.sample(0.02, 0.0)
    c.sample(t_next, 0.0)
    assert c.now(0.0) == pytest.approx(0.01)
