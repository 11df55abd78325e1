"""The vehicle's clock going wrong (issue 12, item 3): a spoofed stamp, a jump forward or back,
a reboot, duplicates. Never a crash, counts that add up, genuine samples used again after a jump,
a flight clock that only moves forward by the vehicle's own steps, and the session's warnings.
"""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_link_session import Clock, Vehicle, flying

from offboard.flight.outcome import Level
from offboard.link.events import ClockJumped, StampIgnored
from offboard.link.telemetry import CLOCK_BACK_MS, CLOCK_JUMP_MS, JumpKind, TelemetryAssembler

U32 = 0xFFFFFFFF
V = Vehicle()


def lpn(t_ms: int, x: float = 1.0):
    return V.wire(mavlink.MAVLink_local_position_ned_message(t_ms, x, 2.0, -3.0, 0.0, 0.0, 0.0))


def assembler() -> TelemetryAssembler:
    a = TelemetryAssembler()
    a.feed(V.heartbeat())
    return a


def feed(a: TelemetryAssembler, stamps: list[int]) -> list[tuple[int, float]]:
    """(stamp, flight time) of every stamp that became a sample."""
    used = []
    for t in stamps:
        if a.feed(lpn(t)) is not None:
            vt = a.vehicle_time_s
            assert vt is not None
            used.append((t, vt))
    return used


def test_one_spoofed_stamp_changes_nothing():
    a = assembler()
    genuine = list(range(1000, 3000, 10))
    stamps = [*genuine[:100], U32, *genuine[100:]]
    used = feed(a, stamps)
    assert [t for t, _ in used] == genuine  # every genuine sample, the spoof never
    assert a.jump_samples == 1 and a.clock_jumps == 0 and a.skipped_samples == 0
    assert a.vehicle_time_s == genuine[-1] / 1000.0


def test_a_reboot_is_a_confirmed_jump_and_flight_time_goes_on():
    a = assembler()
    before = list(range(50_000, 52_000, 10))
    after = list(range(300, 2_300, 10))  # time_boot_ms back near 0
    used = feed(a, before + after)
    assert [t for t, _ in used] == before + after[1:]  # the first after the reboot: candidate
    assert a.clock_jumps == 1 and a.last_jump is not None
    assert a.last_jump.kind is JumpKind.REBOOT
    assert (a.last_jump.from_ms, a.last_jump.to_ms) == (before[-1], after[0])
    times = [vt for _, vt in used]
    assert all(b > a_ for a_, b in itertools.pairwise(times))
    # the flight clock advanced by the vehicle's own steps only, 10 ms each: the candidate's
    # step (a sample not used, but time that passed) counts, the jump does not
    assert abs(times[-1] - times[0] - 0.01 * len(times)) < 1e-9


def test_a_forward_jump_of_the_vehicle_clock_is_followed():
    a = assembler()
    before = list(range(1000, 2000, 10))
    after = list(range(10_000_000, 10_001_000, 10))
    used = feed(a, before + after)
    assert [t for t, _ in used] == before + after[1:]
    assert a.clock_jumps == 1 and a.last_jump.kind is JumpKind.FORWARD
    assert a.vehicle_time_s < 3.0  # not 10,000 s: the jump is removed


stamp_steps = st.one_of(
    st.integers(1, 30),  # normal
    st.just(0),  # duplicate
    st.integers(-CLOCK_BACK_MS, -1),  # reordered
    st.integers(CLOCK_JUMP_MS + 1, 2**32),  # jump forward / spoof
    st.integers(-(2**32), -CLOCK_BACK_MS - 1),  # jump back
    st.just("reboot"),
    st.just("u32"),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(stamp_steps, max_size=60), st.integers(2, 150), st.integers(0, U32 - 2000))
def test_any_sequence_of_stamps_never_crashes_and_genuine_samples_come_back(steps, tail, where):
    a = assembler()
    t = 1000
    stamps = []
    for step in steps:
        if step == "reboot":
            t = 5
        elif step == "u32":
            t = U32
        else:
            t = min(max(t + step, 0), U32)
        stamps.append(t)
    used = feed(a, stamps)
    # counts add up: every finite LOCAL_POSITION_NED is a sample, a skip or a jump candidate
    assert a.samples + a.skipped_samples + a.jump_samples == len(stamps)
    assert a.samples == len(used)
    # the flight clock only goes forward
    times = [vt for _, vt in used]
    assert all(b > x for x, b in itertools.pairwise(times))
    # then a genuine vehicle streams on at 100 Hz, its clock anywhere (near the last stamp,
    # or not): at most the first one (a jump's candidate), or the first second of them
    # (CLOCK_BACK_MS: taken for reordered packets when just behind the last sample), is lost
    start = stamps[-1] if stamps and where % 2 else where
    start = min(start, U32 - 10 * (tail + 1))
    genuine = [start + 10 * (k + 1) for k in range(tail)]
    used_after = feed(a, genuine)
    lost = tail - len(used_after)
    assert lost <= max(1, CLOCK_BACK_MS // 10 + 1), (stamps[-3:], genuine[:3], lost)
    assert [g for g, _ in used_after] == genuine[lost:]  # and from then on every one
    assert a.samples + a.skipped_samples + a.jump_samples == len(stamps) + tail


def test_the_session_warns_of_ignored_stamps_and_jumps():
    s, v, clock, _ = flying()
    now = clock.now
    assert s.receive(lpn(U32), now) is None
    for _ in range(3):
        s.receive(v.position(), now)
    clock.poll(s)
    assert next(e for e in clock.events if isinstance(e, StampIgnored)).t_ms == U32
    assert s.controlling  # the flight goes on
    v.t_ms = 100  # a reboot: its clock restarts
    for _ in range(3):
        s.receive(v.position(), now)
    clock.poll(s)
    jumps = [e for e in clock.events if isinstance(e, ClockJumped)]
    assert len(jumps) == 1 and jumps[0].kind == "reboot"
    warnings = Clock.lines(clock, Level.WARNING)
    assert any("ignored a LOCAL_POSITION_NED stamped 4294967295" in w for w in warnings)
    assert any("clock jumped (reboot" in w for w in warnings)


def test_a_flood_of_spoofed_stamps_is_told_a_few_times_only():
    s, _v, clock, _ = flying()
    for k in range(1000):
        s.receive(lpn(U32 - 2 * CLOCK_JUMP_MS * (k % 2)), clock.now)  # never two in a row
    clock.poll(s)
    told = [e.count for e in clock.events if isinstance(e, StampIgnored)]
    assert told == [1, 10, 100, 1000]
