"""offboard.stats against known answers: Wilson's interval by hand, scipy's documented Wilcoxon
example (and its exact p-value by enumerating every sign pattern), the seeded bootstrap."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from offboard import stats
from offboard.compare import aggregate, paired_tests


def test_wilson_interval_of_7_of_10_matches_the_hand_formula() -> None:
    z = 1.959963984540054  # the 97.5 % normal quantile
    n, p = 10, 0.7
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    low, high = stats.reached_interval(7, 10)
    assert (low, high) == pytest.approx((centre - half, centre + half), abs=1e-12)
    assert (low, high) == pytest.approx((0.3968, 0.8922), abs=1e-4)  # the textbook value


def test_wilson_interval_at_the_edges() -> None:
    low, high = stats.reached_interval(10, 10)
    assert high == pytest.approx(1.0) and low == pytest.approx(0.7225, abs=1e-4)
    low, high = stats.reached_interval(0, 10)
    assert low == pytest.approx(0.0, abs=1e-12) and high == pytest.approx(0.2775, abs=1e-4)
    assert stats.reached_interval(0, 0) == [0.0, 1.0]
    with pytest.raises(ValueError):
        stats.reached_interval(3, 2)


# scipy.stats.wilcoxon's documented example: differences in height of cross- and self-fertilised
# corn plants (Fisher, after Darwin); statistic 24, two-sided p = 0.041259765625.
DARWIN = [6, 8, 14, 16, 23, 24, 28, 29, 41, -48, 49, 56, 60, -67, 75]


def test_wilcoxon_matches_scipys_documented_example() -> None:
    t = stats.paired_wilcoxon(DARWIN, [0] * len(DARWIN))
    assert t.statistic == 24.0
    assert t.p_value == pytest.approx(0.041259765625, rel=1e-12)
    assert t.significant and t.pairs == 15 and t.nonzero == 15
    assert t.median_difference == 24.0  # sorted: -67, -48, 6, 8, 14, 16, 23, 24, ...


def test_wilcoxon_exact_p_value_by_enumerating_the_signs() -> None:
    """Under H0 each rank's sign is a fair coin: p = P(min(W+, W-) <= 24) over 2^15 patterns."""
    ranks = np.argsort(np.argsort(np.abs(DARWIN))) + 1  # no ties in DARWIN
    total = ranks.sum()
    w_plus = sum(r for r, d in zip(ranks, DARWIN, strict=True) if d > 0)
    observed = min(w_plus, total - w_plus)
    count = 0
    for signs in itertools.product((0, 1), repeat=len(ranks)):
        w = int(np.dot(signs, ranks))
        count += min(w, total - w) <= observed
    assert observed == 24
    assert stats.paired_wilcoxon(DARWIN, [0] * 15).p_value == pytest.approx(count / 2**15)


def test_wilcoxon_of_equal_samples_and_its_sign() -> None:
    same = stats.paired_wilcoxon([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert same.p_value == 1.0 and same.nonzero == 0 and not same.significant
    lower = stats.paired_wilcoxon(np.arange(10.0), np.arange(10.0) + 1 + np.arange(10) * 0.1)
    assert lower.median_difference < 0
    assert lower.p_value == pytest.approx(2 / 2**10)  # every difference negative, exact
    with pytest.raises(ValueError):
        stats.paired_wilcoxon([1.0, 2.0], [1.0])


def test_bootstrap_interval_is_seeded_and_near_the_normal_one_for_many_values() -> None:
    x = np.random.default_rng(7).normal(5.0, 2.0, 400)
    a, b = stats.mean_interval(x, seed=3), stats.mean_interval(x, seed=3)
    assert a == b
    assert a != stats.mean_interval(x, seed=4)
    half = 1.96 * x.std(ddof=1) / math.sqrt(x.size)
    assert a is not None
    assert a[0] < x.mean() < a[1]
    assert (a[1] - a[0]) / 2 == pytest.approx(half, rel=0.1)


def test_bootstrap_interval_degenerate_cases() -> None:
    assert stats.mean_interval([2.5, 2.5, 2.5]) == [2.5, 2.5]
    assert stats.mean_interval([1.0]) is None
    assert stats.mean_interval([1.0, np.nan]) is None


def _fig(seed: int, reached: bool, t: float, rms: float) -> dict:
    other = dict.fromkeys(
        ("final_distance_m", "max_thrust", "saturated_fraction", "input_total_variation",
         "controller_step_ms"), 0.5)  # fmt: skip
    return {"seed": seed, "reached": reached, "time_to_target_s": t, "rms_path_error_m": rms,
            **other}  # fmt: skip


def test_aggregate_adds_intervals_and_keeps_mean_and_worst() -> None:
    rows = [_fig(s, s < 7, 10.0 + s, 1.0) for s in range(10)]
    agg = aggregate(rows)
    assert agg["reached_fraction"] == 0.7
    assert agg["reached_interval"] == pytest.approx([0.3968, 0.8922], abs=1e-4)
    t = agg["time_to_target_s"]
    assert t["mean"] == 14.5 and t["worst"] == 19.0
    assert t["interval"][0] < 14.5 < t["interval"][1]
    assert agg["rms_path_error_m"]["interval"] == [1.0, 1.0]


def test_paired_tests_compare_every_pair_on_the_same_seeds() -> None:
    a = [_fig(s, True, 9.0 + 0.1 * s, 0.2) for s in range(10)]
    b = [_fig(s, True, 12.0 + 0.2 * s, 0.2) for s in range(10)]
    out = paired_tests({"improved": {"paper": a}, "pid": {"paper": b}})
    t = out["paper"]["improved vs pid"]
    assert t["time_to_target_s"]["significant"] and t["time_to_target_s"]["median_difference"] < 0
    assert t["rms_path_error_m"]["p_value"] == 1.0
    with pytest.raises(ValueError, match="same seeds"):
        paired_tests({"improved": {"paper": a}, "pid": {"paper": b[::-1]}})
