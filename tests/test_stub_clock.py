"""The stub's pacing (sitl_stub.clock), pure: wall times given, known answers."""

from __future__ import annotations

import math

from sitl_stub.clock import (
    DISCOVERY_HEARTBEAT_PERIOD_S,
    MAX_TICKS_PER_CALL,
    MAX_WAIT_S,
    Clock,
    Plan,
)

TICK_US = 1000  # 1 kHz physics


def realtime(wall0: float = 0.0) -> Clock:
    clock = Clock(lockstep=False, answer_timeout_s=0.5, start_timeout_s=3.0, wall0=wall0)
    clock.begin(has_peer=False)
    clock.running(wall0, 0)
    return clock


def lockstep_waiting(now: float = 10.0) -> Clock:
    """Lockstep with a peer, the t = 0 frame on the wire, waiting for its answer since now."""
    clock = Clock(lockstep=True, answer_timeout_s=0.5, start_timeout_s=3.0, wall0=0.0)
    clock.begin(has_peer=True)
    clock.frame_sent(0)
    clock.running(now, 0)
    return clock


def test_realtime_runs_the_ticks_the_wall_clock_asks_for() -> None:
    clock = realtime()
    assert clock.started and clock.free_run
    assert clock.plan(0.25, 0, TICK_US) == Plan(ticks=250, realtime=True)
    assert clock.plan(0.25, 249_500, TICK_US).ticks == 0  # half a tick left: wait
    assert clock.plan(0.25, 260_000, TICK_US).ticks == 0  # ahead: nothing
    assert clock.plan(5.0, 0, TICK_US).ticks == MAX_TICKS_PER_CALL  # far behind: capped


def test_realtime_slips_when_more_than_a_quarter_second_behind() -> None:
    clock = realtime()
    clock.settle(0.45, 250_000)  # 0.2 s behind: keeps catching up
    assert (clock.anchor_wall, clock.anchor_us) == (0.0, 0)
    assert clock.plan(0.45, 250_000, TICK_US).ticks == 200
    clock.settle(5.0, 2_000_000)  # 3 s behind: the anchor moves, no burst
    assert (clock.anchor_wall, clock.anchor_us) == (5.0, 2_000_000)
    assert clock.plan(5.015625, 2_000_000, TICK_US).ticks == 15


def test_realtime_sleeps_until_the_next_event() -> None:
    clock = realtime()
    assert math.isclose(clock.wait_s(0.004, 0, TICK_US, next_event_us=10_000), 0.006)
    assert clock.wait_s(0.0, 0, TICK_US, next_event_us=1_000_000) == MAX_WAIT_S
    assert clock.wait_s(0.02, 0, TICK_US, next_event_us=10_000) == 0.0  # overdue
    # an event due before the next tick still waits for that tick
    assert math.isclose(clock.wait_s(0.0, 0, TICK_US, next_event_us=0), 0.001)


def test_lockstep_waits_for_the_first_packet_or_the_start_timeout() -> None:
    clock = Clock(lockstep=True, answer_timeout_s=0.5, start_timeout_s=3.0, wall0=1.0)
    assert not clock.started
    assert clock.plan(3.9, 0, TICK_US) == Plan()
    assert clock.plan(4.0, 0, TICK_US) == Plan(start=True)
    assert clock.wait_s(2.0, 0, TICK_US, next_event_us=0) == MAX_WAIT_S


def test_lockstep_without_a_peer_starts_in_real_time() -> None:
    clock = Clock(lockstep=True, answer_timeout_s=0.5, start_timeout_s=3.0, wall0=0.0)
    clock.begin(has_peer=False)
    clock.frame_sent(0)
    clock.running(3.0, 0)
    assert clock.free_run and not clock.waiting
    assert clock.plan(3.125, 0, TICK_US) == Plan(ticks=125, realtime=True)
    clock.answered(0)  # a setpoint: lockstep from now on
    assert clock.plan(3.2, 0, TICK_US) == Plan(ticks=MAX_TICKS_PER_CALL)


def test_lockstep_holds_until_the_frame_is_answered() -> None:
    clock = lockstep_waiting(now=10.0)
    assert clock.waiting and clock.wait_deadline == 10.5
    assert clock.plan(10.2, 0, TICK_US) == Plan()
    assert clock.wait_s(10.2, 0, TICK_US, next_event_us=0) == MAX_WAIT_S
    assert math.isclose(clock.wait_s(10.48, 0, TICK_US, next_event_us=0), 0.02)
    clock.answered(0)
    assert not clock.waiting and not clock.unanswered
    assert clock.plan(10.2, 0, TICK_US) == Plan(ticks=MAX_TICKS_PER_CALL)
    assert clock.wait_s(10.2, 0, TICK_US, next_event_us=0) == 0.0
    # run ticks until a boundary at which a frame went out unanswered
    assert not clock.must_wait(boundary=True)  # nothing sent since the answer
    clock.frame_sent(10)
    assert not clock.must_wait(boundary=False)
    assert clock.must_wait(boundary=True)
    clock.wait_for_answer(10.3)
    assert clock.waiting and clock.wait_deadline == 10.8


def test_lockstep_falls_back_to_real_time_without_an_answer() -> None:
    clock = lockstep_waiting(now=10.0)
    assert clock.plan(10.5, 0, TICK_US) == Plan(fell_back=True)
    assert clock.free_run and not clock.waiting
    assert (clock.anchor_wall, clock.anchor_us) == (10.5, 0)
    assert clock.plan(10.5625, 0, TICK_US) == Plan(ticks=62, realtime=True)
    assert not clock.must_wait(boundary=True)  # free-running: no stop at frames
    clock.frame_sent(50)
    clock.answered(50)
    assert not clock.free_run
    assert clock.plan(10.6, 50_000, TICK_US) == Plan(ticks=MAX_TICKS_PER_CALL)


def test_answers_to_older_frames_are_stale_and_release_nothing() -> None:
    clock = lockstep_waiting()
    clock.answered(0)
    for t_ms in (10, 20, 30):
        clock.frame_sent(t_ms)
    assert clock.is_stale(10) and clock.is_stale(20)
    assert not clock.is_stale(30)  # the latest
    assert not clock.is_stale(0)  # 0: "the latest"
    assert not clock.is_stale(25)  # never sent: not provably old
    clock.wait_for_answer(11.0)
    clock.answered(20)
    assert clock.waiting and clock.unanswered
    clock.answered(30)
    assert not clock.waiting and not clock.unanswered


def test_realtime_never_calls_an_answer_stale() -> None:
    clock = realtime()
    clock.frame_sent(10)
    clock.frame_sent(20)
    assert not clock.is_stale(10)
    assert not clock.must_wait(boundary=True)


def test_lockstep_heartbeat_once_a_wall_second() -> None:
    clock = lockstep_waiting()
    assert clock.heartbeat_due(0.0)  # none sent yet
    clock.heartbeat_sent(5.0)
    assert not clock.heartbeat_due(5.9)
    assert clock.heartbeat_due(6.0)
    assert not realtime().heartbeat_due(100.0)  # real time: the vehicle's own 1 Hz


def test_lockstep_pauses_when_its_controller_is_gone_and_resumes_on_a_packet() -> None:
    """Once answered, pause_after_us of simulated time without an answer pauses the clock (no
    ticks, the loop sleeps); resume() runs to the next frame and waits for its answer."""
    clock = Clock(True, answer_timeout_s=0.5, start_timeout_s=3.0, wall0=0.0, pause_after_us=2_000)
    clock.begin(has_peer=True)
    clock.frame_sent(0)
    clock.running(1.0, 0)
    assert clock.plan(1.1, 0, TICK_US) == Plan()  # waiting for the first answer: never gone
    assert not clock.gone(10**9)  # nobody has answered yet: not gone, however long
    clock.answered(0, t_us=0)
    assert clock.plan(1.2, 0, TICK_US) == Plan(ticks=MAX_TICKS_PER_CALL)
    clock.frame_sent(10)
    clock.wait_for_answer(1.2)
    assert clock.plan(1.7, 1_000, TICK_US) == Plan(fell_back=True)  # free-runs for the failsafe
    assert clock.plan(1.701, 1_000, TICK_US).ticks == 1
    assert clock.plan(1.702, 2_000, TICK_US) == Plan(paused=True)  # 2 ms since the answer
    assert clock.paused
    assert clock.plan(9.0, 2_000, TICK_US) == Plan()  # stays paused, however late
    assert clock.wait_s(9.0, 2_000, TICK_US, next_event_us=2_000) == MAX_WAIT_S
    clock.resume(t_us=2_000)
    assert not clock.paused and not clock.free_run
    assert clock.plan(9.1, 2_000, TICK_US) == Plan(ticks=MAX_TICKS_PER_CALL)
    clock.frame_sent(20)
    assert clock.must_wait(boundary=True)  # the next frame waits for its answer again
    clock.wait_for_answer(9.1)
    assert clock.plan(9.6, 3_000, TICK_US) == Plan(fell_back=True)
    assert clock.plan(9.601, 3_000, TICK_US).ticks == 1
    assert clock.plan(9.602, 4_000, TICK_US) == Plan(paused=True)  # nobody answered: again


def test_a_clock_without_pause_after_never_pauses() -> None:
    clock = lockstep_waiting(now=0.0)
    clock.answered(0, t_us=0)
    clock.frame_sent(10)
    clock.wait_for_answer(0.0)
    assert clock.plan(0.5, 0, TICK_US) == Plan(fell_back=True)
    assert not clock.gone(10**12)
    assert clock.plan(100.0, 0, TICK_US).realtime


def test_lockstep_heartbeat_fast_until_the_clock_starts() -> None:
    clock = Clock(lockstep=True, answer_timeout_s=0.5, start_timeout_s=3.0, wall0=0.0)
    clock.heartbeat_sent(1.0)
    assert not clock.heartbeat_due(1.0 + DISCOVERY_HEARTBEAT_PERIOD_S / 2)
    assert clock.heartbeat_due(1.0 + DISCOVERY_HEARTBEAT_PERIOD_S)
    clock.begin(has_peer=True)
    assert not clock.heartbeat_due(1.5)  # started: once a wall second
