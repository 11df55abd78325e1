"""Statistics of a sweep, with scipy: 95 % intervals and a paired test between controllers.

- ``reached_interval(k, n)``: Wilson score interval of a reached fraction k / n.
- ``mean_interval(values, seed)``: bootstrap (BCa, ``scipy.stats.bootstrap``) interval of a mean,
  from a seeded generator, so the same values always give the same interval.
- ``paired_wilcoxon(a, b)``: Wilcoxon signed-rank test of two controllers flown on the same seeds
  (a[i] and b[i] from seed i), two-sided; exact p-value while there are no ties or zero
  differences (scipy's "auto" method), normal approximation otherwise.

Every interval is a pair ``[low, high]`` (JSON-ready lists of floats).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

CONFIDENCE = 0.95
SIGNIFICANCE = 0.05
"""A paired difference is called significant when its two-sided p-value is below this."""
BOOTSTRAP_RESAMPLES = 9999
BOOTSTRAP_SEED = 0


def reached_interval(reached: int, flights: int, confidence: float = CONFIDENCE) -> list[float]:
    """Wilson score interval [low, high] of the fraction reached / flights (0 <= low <= high <= 1).

    No flights: [0, 1] (nothing is known).
    """
    from scipy import stats  # 0.8 s to import: only where a figure is computed

    if flights < 0 or not 0 <= reached <= max(flights, 0):
        raise ValueError(f"need 0 <= reached <= flights, got {reached} of {flights}")
    if flights == 0:
        return [0.0, 1.0]
    ci = stats.binomtest(reached, flights).proportion_ci(confidence, method="wilson")
    return [float(ci.low), float(ci.high)]


def mean_interval(
    values: Sequence[float] | np.ndarray,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = CONFIDENCE,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> list[float] | None:
    """Bootstrap (BCa) interval [low, high] of the mean of values, resampled with a generator
    seeded by ``seed``. Equal values: [v, v]; fewer than 2 values: None (no interval)."""
    from scipy import stats  # 0.8 s to import: only where a figure is computed

    x = np.asarray(values, dtype=float)
    if x.size < 2 or not np.all(np.isfinite(x)):
        return None
    if np.ptp(x) == 0.0:
        return [float(x[0]), float(x[0])]
    with warnings.catch_warnings():
        # BCa on a handful of values may warn (e.g. nearly degenerate); fall back below.
        warnings.simplefilter("ignore")
        res = stats.bootstrap(
            (x,),
            np.mean,
            n_resamples=resamples,
            confidence_level=confidence,
            method="BCa",
            rng=np.random.default_rng(seed),
        )
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if not (math.isfinite(low) and math.isfinite(high)):
            res = stats.bootstrap(
                (x,),
                np.mean,
                n_resamples=resamples,
                confidence_level=confidence,
                method="percentile",
                rng=np.random.default_rng(seed),
            )
            low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return [low, high]


@dataclass(frozen=True)
class PairedTest:
    """Wilcoxon signed-rank test of a - b over paired seeds.

    statistic: scipy's (the smaller of the signed-rank sums); p_value: two-sided; pairs: seeds
    compared; nonzero: pairs with a - b != 0 (the others carry no rank); median_difference:
    median of a - b in the figure's unit (negative: a is lower).
    """

    statistic: float
    p_value: float
    pairs: int
    nonzero: int
    median_difference: float

    @property
    def significant(self) -> bool:
        return self.p_value < SIGNIFICANCE

    def as_dict(self) -> dict[str, float | int | bool]:
        return {
            "statistic": self.statistic,
            "p_value": self.p_value,
            "pairs": self.pairs,
            "nonzero": self.nonzero,
            "median_difference": self.median_difference,
            "significant": self.significant,
        }


def paired_wilcoxon(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> PairedTest:
    """Wilcoxon signed-rank test of a against b, a[i] and b[i] from the same seed.

    Every difference zero (or no pairs): p = 1, nothing to tell apart.
    """
    from scipy import stats  # 0.8 s to import: only where a figure is computed

    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"paired samples need equal 1-D shapes, got {x.shape} and {y.shape}")
    d = x - y
    nonzero = int(np.count_nonzero(d))
    median = float(np.median(d)) if d.size else 0.0
    if nonzero == 0:
        return PairedTest(0.0, 1.0, int(d.size), 0, median)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "sample size too small for normal approximation"
        res = stats.wilcoxon(x, y, alternative="two-sided")
    return PairedTest(float(res.statistic), float(res.pvalue), int(d.size), nonzero, median)
