"""The transition table and the deadlines: every move checked, every phase bounded in time."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_link_session import DISARMED, POSCTL, Clock, Vehicle, commands, drive, flying

from offboard.flight import outcome
from offboard.link import session as session_module
from offboard.link.events import Outcome
from offboard.link.phases import (
    DEADLINES,
    TERMINAL,
    TRANSITIONS,
    Phase,
    TransitionError,
    Trigger,
    next_phase,
)
from offboard.link.session import Session, SessionSettings

FIELDS = {f.name: f for f in dataclasses.fields(SessionSettings)}


def test_pairs_not_in_the_table_are_rejected():
    for phase, trigger, target in itertools.product(Phase, Trigger, Phase):
        allowed = TRANSITIONS.get((phase, trigger), frozenset())
        if target in allowed:
            assert next_phase(phase, trigger, target) is target
        else:
            with pytest.raises(TransitionError):
                next_phase(phase, trigger, target)


def test_terminal_phases_have_no_way_out():
    assert not [key for key in TRANSITIONS if key[0] in TERMINAL]


def test_every_phase_is_reachable_and_can_end():
    reach = {Phase.CONNECTING}
    while True:
        more = {t for (p, _), ts in TRANSITIONS.items() if p in reach for t in ts} - reach
        if not more:
            break
        reach |= more
    assert reach == set(Phase)
    for phase in set(Phase) - TERMINAL:
        seen, todo = {phase}, [phase]
        while todo:
            p = todo.pop()
            for (q, _), ts in TRANSITIONS.items():
                if q == p:
                    todo += [t for t in ts if t not in seen]
                    seen |= ts
        assert seen & TERMINAL, phase


def test_every_phase_has_a_deadline_from_the_settings():
    assert set(DEADLINES) == set(Phase)
    for phase, deadlines in DEADLINES.items():
        assert bool(deadlines) == (phase not in TERMINAL), phase
        for d in deadlines:
            assert FIELDS[d.setting].type == "float", d
            assert (phase, d.trigger) in TRANSITIONS, (phase, d)


def test_exit_codes_are_still_importable_from_the_session():
    assert session_module.EXIT_OK == outcome.EXIT_OK == 0
    assert session_module.EXIT_NO_VEHICLE == 3
    assert session_module.EXIT_REFUSED == 4
    assert session_module.EXIT_FAILSAFE == 5
    assert session_module.EXIT_INTERRUPTED == 130
    assert {outcome.exit_code(o) for o in Outcome} == {0, 3, 4, 5, 130}


# --- each deadline fires when time passes with no input -----------------------------------------


def silence(s: Session, clock: Clock, seconds: float, heartbeats: Vehicle | None = None) -> float:
    """Poll every 10 ms with nothing received (or only a heartbeat every 0.5 s from
    ``heartbeats``: the vehicle is there, its telemetry is not), until finished; returns the
    time spent."""
    start = clock.now
    while not s.finished and clock.now < start + seconds:
        clock.now = round(clock.now + 0.01, 6)
        if heartbeats is not None and round(clock.now * 100) % 50 == 0:
            s.receive(heartbeats.heartbeat(), clock.now)
        clock.poll(s)
    return clock.now - start


def fired_at(waited: float, limit_s: float) -> bool:
    """Within one 10 ms poll after the limit."""
    return limit_s - 1e-9 <= waited <= limit_s + 0.01 + 1e-9


def until(s: Session, v: Vehicle, clock: Clock, phase: Phase, **kw) -> None:
    while s.phase != phase:
        assert not s.finished and clock.now < 10.0, s.phase
        drive(s, v, clock, 0.01, **kw)


def test_connecting_gives_up_after_connect_timeout():
    s, clock = Session(0.5), Clock()
    s.start(0.0)
    waited = silence(s, clock, 20.0)
    assert s.outcome == Outcome.NO_VEHICLE and s.phase == Phase.FAILED
    assert fired_at(waited, s.s.connect_timeout_s)


def test_streaming_without_a_sample_gives_up_after_telemetry_timeout():
    s, v, clock = Session(0.5), Vehicle(), Clock()
    s.start(0.0)
    s.receive(v.heartbeat(), 0.0)
    assert s.phase == Phase.STREAMING
    waited = silence(s, clock, 20.0, heartbeats=v)
    assert s.outcome == Outcome.REFUSED and "no LOCAL_POSITION_NED" in outcome.reason_text(s)
    assert fired_at(waited, s.s.telemetry_timeout_s)


def test_streaming_after_the_first_sample_gives_up_when_telemetry_stops():
    s, v, clock = Session(0.5), Vehicle(), Clock()
    s.start(0.0)
    s.receive(v.heartbeat(), 0.0)
    s.receive(v.position(), 0.0)
    waited = silence(s, clock, 20.0, heartbeats=v)
    assert s.outcome == Outcome.REFUSED
    assert "telemetry lost during the streaming step" in outcome.reason_text(s)
    assert fired_at(waited, s.s.telemetry_timeout_s)


@pytest.mark.parametrize("phase", [Phase.OFFBOARD, Phase.ARMING])
def test_handshake_steps_give_up_when_telemetry_stops(phase):
    s, v, clock = Session(0.5), Vehicle(), Clock()
    s.start(0.0)
    until(s, v, clock, phase, ack=phase == Phase.ARMING)
    v.base_mode = DISARMED  # its heartbeats go on, showing the step not done yet
    waited = silence(s, clock, 20.0, heartbeats=v)
    assert s.outcome == Outcome.REFUSED
    assert f"telemetry lost during the {phase.value} step" in outcome.reason_text(s)
    assert fired_at(waited, s.s.stale_abort_s)


def test_active_fails_safe_when_telemetry_stops_and_stopping_ends_without_an_answer():
    s, _v, clock, _ = flying()
    start = clock.now
    while s.phase == Phase.ACTIVE:
        clock.now = round(clock.now + 0.01, 6)
        clock.poll(s)
    assert s.phase == Phase.STOPPING and fired_at(clock.now - start, s.s.stale_abort_s)
    waited = silence(s, clock, 20.0)
    assert s.outcome == Outcome.FAILSAFE and "telemetry lost" in outcome.failsafe_text(s.failsafe)
    assert waited <= s.s.stop_timeout_s


def test_stopping_ends_at_its_deadline_when_the_vehicle_keeps_working_on_it():
    s, v, clock, _ = flying()
    out: list = []
    while s.phase == Phase.ACTIVE:
        clock.now = round(clock.now + 0.01, 6)
        out = clock.poll(s)
    start = clock.now
    for c in commands(out):  # the hold request, answered IN_PROGRESS, then silence
        s.receive(v.ack(c.command, mavlink.MAV_RESULT_IN_PROGRESS), clock.now)
    silence(s, clock, 20.0, heartbeats=v)
    assert s.outcome == Outcome.FAILSAFE
    assert fired_at(clock.now - start, s.s.stop_timeout_s)


def test_leaving_gives_up_when_the_vehicle_stays():
    s, v, clock, _ = flying()
    s.stop(clock.now)
    start = clock.now
    for c in commands(clock.poll(s, clock.now + 0.01)):
        s.receive(v.ack(c.command), clock.now)  # accepted, but the mode never changes
    silence(s, clock, 20.0, heartbeats=v)
    assert s.outcome == Outcome.REFUSED and "stayed in OFFBOARD" in outcome.reason_text(s)
    assert fired_at(clock.now - start, s.s.leave_timeout_s)


def test_landing_gives_up_when_never_on_the_ground():
    s, v, clock, _ = flying(SessionSettings(land=True))
    s.stop(clock.now)
    until(s, v, clock, Phase.LANDING)
    start = clock.now
    silence(s, clock, 100.0, heartbeats=v)  # a slow landing: the vehicle still talks
    assert s.outcome == Outcome.REFUSED and "not landed 60 s" in outcome.reason_text(s)
    assert fired_at(clock.now - start, s.s.land_timeout_s)


# --- a vehicle that goes silent, in every phase (issue 12, item 2) -------------------------------

SILENCE_BOUND_S = 5.0  # a silent vehicle ends the session with a named reason within this


def _in_phase(phase: Phase) -> tuple[Session, Clock]:
    """A session brought to ``phase`` by a vehicle that then says nothing more."""
    if phase == Phase.CONNECTING:
        s, clock = Session(0.5, SessionSettings(connect_timeout_s=SILENCE_BOUND_S - 1)), Clock()
        s.start(0.0)
        return s, clock
    if phase in (Phase.STREAMING, Phase.PREARM):
        autopilot = mavlink.MAV_AUTOPILOT_PX4
        if phase == Phase.PREARM:
            autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        s, v, clock = Session(0.5), Vehicle(autopilot), Clock()
        s.start(0.0)
        s.receive(v.heartbeat(), 0.0)
        if phase == Phase.STREAMING:
            s.receive(v.position(), 0.0)
        assert s.phase == phase
        return s, clock
    if phase in (Phase.OFFBOARD, Phase.ARMING):
        s, v, clock = Session(0.5), Vehicle(), Clock()
        s.start(0.0)
        until(s, v, clock, phase, ack=phase == Phase.ARMING)
        return s, clock
    s, v, clock, _ = flying(SessionSettings(land=phase == Phase.LANDING))
    if phase == Phase.LEAVING:
        s.stop(clock.now)
    elif phase == Phase.LANDING:
        s.stop(clock.now)
        until(s, v, clock, Phase.LANDING)
    elif phase == Phase.STOPPING:
        v.custom_mode = POSCTL  # a pilot takes over in a mode that does not hold by itself
        s.receive(v.heartbeat(), clock.now)  # doubted until a second HEARTBEAT says so too
        clock.now += s.s.contradiction_confirm_s
        s.receive(v.heartbeat(), clock.now)
        clock.poll(s)
    assert s.phase == phase
    return s, clock


@pytest.mark.parametrize("phase", sorted(set(Phase) - TERMINAL, key=list(Phase).index))
def test_a_silent_vehicle_ends_every_phase_with_a_named_reason(phase):
    s, clock = _in_phase(phase)
    waited = silence(s, clock, 200.0)
    assert s.finished, phase
    assert waited <= SILENCE_BOUND_S + 1e-9, (phase, waited)
    assert outcome.exit_code(s.outcome) in (3, 4, 5), (phase, s.outcome)  # never "ok"
    reason = outcome.reason_text(s)
    assert reason, phase
    # STOPPING keeps the failsafe that put it there (here: a pilot took over) as its reason
    silent_words = ("no heartbeat", "went silent", "telemetry lost", "did not answer", "took over")
    assert any(w in reason for w in silent_words), (phase, reason)


def test_silence_while_landing_is_not_a_slow_landing():
    s, clock = _in_phase(Phase.LANDING)
    waited = silence(s, clock, 100.0)
    assert fired_at(waited, s.s.silent_timeout_s) and waited < s.s.land_timeout_s
    assert "went silent during the landing step" in outcome.reason_text(s)
