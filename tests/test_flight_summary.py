"""The summary is consistent by construction (issue 12, item 3): reached implies the final
distance within the radius; the streaming FlightStats gives what summarize_flight gives for the
same steps; the fixed-size histogram's percentiles are within its resolution of the true ones;
deadline misses and steps add up to the periods flown."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.config import REACH_RADIUS_M, Config
from offboard.flight.summary import (
    FlightStats,
    LogHistogram,
    PeriodCounter,
    ReachTracker,
    controller_counters,
    summarize_flight,
)

DT = 0.01
TARGET = (1.0, 0.0, -1.0)


def test_reached_then_left_is_not_reached():
    # inside for 2 s, then 5 m away at the end (the spoofed sample of issue 12)
    t = np.arange(300) * DT
    d = np.where(t < 2.0, 0.1, 5.0)
    r = ReachTracker(DT)
    for ti, di in zip(t, d, strict=True):
        r.add(float(ti), float(di))
    assert not r.reached and r.entered_s is None


steps_st = st.lists(
    st.tuples(
        st.integers(1, 4),  # periods to the next step (1: on time)
        st.floats(0.0, 2.0 * REACH_RADIUS_M),  # distance, m
        st.floats(0.0, 1.0),  # thrust
        st.floats(0.01, 500.0),  # step ms
    ),
    max_size=400,
)


@settings(max_examples=200, deadline=None)
@given(steps_st)
def test_streaming_stats_equal_the_summary_of_the_same_steps(steps):
    stats = FlightStats(TARGET, DT)
    k = 0
    t, pos, thrust, ms = [], [], [], []
    for gap, dist, th, step_ms in steps:
        k += gap
        p = np.asarray(TARGET) + np.array([dist, 0.0, 0.0])
        stats.add(k * DT, p, th, step_ms)
        t.append(k * DT)
        pos.append(p)
        thrust.append(th)
        ms.append(step_ms)
    cfg = Config()
    a = stats.summary(None, 0, cfg).to_json()
    b = summarize_flight(
        t,
        np.asarray(pos).reshape(len(t), 3),
        thrust,
        TARGET,
        dt_s=DT,
        t0_s=None,
        step_ms=ms,
        nan_commands=0,
        seed=0,
        cfg=cfg,
    ).to_json()
    for key in ("reached", "time_to_target_s", "final_distance_m", "max_thrust", "min_thrust"):
        assert a[key] == pytest.approx(b[key]), key
    assert a["steps"] == b["steps"] == len(steps)
    if a["reached"]:
        assert a["final_distance_m"] <= REACH_RADIUS_M  # by construction
    if steps:
        periods = round((t[-1] - t[0]) / DT) + 1
        assert stats.periods.missed + len(steps) == periods
        assert stats.periods.missed <= periods - 1
        for q in ("p50", "p99"):
            true = float(np.percentile(ms, int(q[1:]), method="inverted_cdf"))
            assert a["controller_step_ms"][q] == pytest.approx(true, rel=0.012), q


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(1e-3, 1e5), min_size=1, max_size=500))
def test_histogram_percentiles_within_its_resolution(values):
    h = LogHistogram()
    for v in values:
        h.add(v)
    for q in (50, 99):
        true = float(np.percentile(values, q, method="inverted_cdf"))
        assert h.percentile(q) == pytest.approx(true, rel=0.012)


def test_histogram_is_fixed_size_and_ignores_non_finite():
    h = LogHistogram()
    size = h._counts.nbytes
    for v in (float("nan"), float("inf"), -1.0, 0.0, 1e9):
        h.add(v)
    assert h._counts.nbytes == size and h.count == 3  # -1 and 0 go low, 1e9 high
    assert LogHistogram().percentiles_ms() == {"p50": None, "p99": None}


def test_controller_counters_read_what_the_controller_counts_and_none_where_it_does_not():
    class Latency:
        unresponsive = 4

    class Counting:
        rejected_observations, filter_resets, filter_resamples, held_resets = 1, 2, 3, 5
        latency = Latency()

    assert controller_counters(Counting()) == {
        "rejected_observations": 1,
        "filter_resets": 2,
        "filter_resamples": 3,
        "held_resets": 5,
        "latency_unresponsive_samples": 4,
    }
    assert set(controller_counters(object()).values()) == {None}  # a user's CommandSource


def _missed(t_s, period_s=DT):
    c = PeriodCounter(period_s)
    for t in t_s:
        c.add(float(t))
    return c.missed


def test_a_stream_on_a_coarser_clock_grid_misses_no_period():
    # PX4 SIH's 100 Hz samples as a recorded flight has them: stamped on a 4 ms grid, 8, 8, 8,
    # 16 ms apart and now and then 8, 8, 8, 8, 8, 16, 8, 16: up to 10 ms early against the
    # 10 ms periods, so rounding puts two in one period and none in the next
    gaps_s = np.array([8, 8, 8, 16] * 6 + [8, 8, 8, 8, 8, 16, 8, 16]) * 1e-3
    t = np.concatenate([[0.0], np.cumsum(np.tile(gaps_s, 78))])
    assert len(t) == 2497 and abs(t[-1] - 24.96) < 1e-9  # the rate is kept
    assert _missed(t) == 0
    rounded = np.round(t / DT)
    assert rounded[-1] + 1 - np.unique(rounded).size > 500  # what counting by rounding said


def test_gaps_count_even_when_a_burst_follows():
    on_time = list(np.arange(100) * DT)
    assert _missed(on_time) == 0
    dropped = on_time[:40] + on_time[45:]  # five samples lost
    assert _missed(dropped) == 5
    # five samples late, then all at once in period 44: periods 40-43 stay missed
    burst = on_time[:40] + [0.441 + 0.0001 * i for i in range(5)] + on_time[45:]
    assert _missed(burst) == 4
    assert _missed([0.0, 0.0, 0.0, 0.03]) == 1  # one early sample makes up one empty period


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.0, 0.05), min_size=1, max_size=300))
def test_misses_never_hide_a_deficit_nor_exceed_the_empty_periods(gaps):
    t = np.cumsum(gaps)
    k = np.round((t - t[0]) / DT)
    periods = int(k[-1]) + 1
    missed = _missed(t)
    assert missed + len(t) >= periods  # a sample covers at most one period
    assert missed <= periods - np.unique(k).size  # never more than the empty periods
