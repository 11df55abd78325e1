"""``offboard tune``: search a controller's parameters on tuning seeds, write a profile TOML.

The search is scipy's differential evolution (``scipy.optimize.differential_evolution``,
strategy best1bin, deferred updating, no polishing) over a few parameters per controller, each
in a bounded range, in log10 space where the range spans decades:

- improved: the perturbation noise std (a factor on all four components), the MPPI temperature,
  the horizon N_P (an integer) and the disturbance observer's time constant;
- pid: factors on the position, velocity P, velocity I and attitude gains (each gain tuple
  scaled as a whole, so the ratio between its axes stays).

The first member of the initial population is the base configuration itself (its values clipped
into the ranges), the others a Latin hypercube from a generator seeded by ``search_seed``; each
generation is one batch of flights (candidates x scenarios x seeds) on the executor, so the
search runs wherever ``offboard compare`` does. A candidate's score is the mean over scenarios
and seeds of: time to target s (a miss counts the duration) + 2 x RMS path error m + 10 x
saturated fraction (lower is better). Differential evolution keeps the best member, so the result
scores no worse than the base on the tuning seeds.

Tuning seeds are never the benchmark seeds (0..9, ``BENCHMARK_SEEDS``): a tuned profile is
judged by ``offboard compare`` on flights it was not chosen on.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from offboard.compare import Executor, Flight, FlightRunner, FlightTask, Progress
from offboard.config import Config, to_toml, with_overrides
from offboard.sim.scenarios import Scenario

BENCHMARK_SEEDS = range(0, 10)
"""The seeds of docs/benchmarks.md; tuning refuses them."""
DEFAULT_FIRST_TUNING_SEED = 100
TUNABLE = ("improved", "pid")


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One searched coordinate.

    key: the dotted config key; low, high: its range (of the value itself, or of the factor on
    the base value when ``factor``); log: searched in log10 space; integer: rounded.
    """

    key: str
    low: float
    high: float
    log: bool = True
    integer: bool = False
    factor: bool = False

    def bounds(self) -> tuple[float, float]:
        if self.log:
            return math.log10(self.low), math.log10(self.high)
        return self.low, self.high

    def value(self, x: float, base: Config) -> Any:
        """The config value at search coordinate x."""
        v = 10.0**x if self.log else x
        if self.integer:
            return round(v)
        if self.factor:
            current = _get(base, self.key)
            if isinstance(current, tuple):
                return tuple(round(c * v, 6) for c in current)
            return round(float(current) * v, 6)
        return round(float(v), 6)

    def start(self, base: Config) -> float:
        """The coordinate of the base configuration's value (clipped into the range)."""
        v = 1.0 if self.factor else float(_get(base, self.key))
        v = min(max(v, self.low), self.high)
        return math.log10(v) if self.log else v


SPACES: dict[str, tuple[Parameter, ...]] = {
    "improved": (
        Parameter("improved.noise_std", 0.25, 4.0, factor=True),
        Parameter("improved.temperature", 0.03, 3.0),
        Parameter("planner.horizon", 10, 60, log=False, integer=True),
        Parameter("improved.disturbance_time_constant_s", 0.2, 5.0),
    ),
    "pid": (
        Parameter("pid.pos_gain", 1 / 3, 3.0, factor=True),
        Parameter("pid.vel_p", 1 / 3, 3.0, factor=True),
        Parameter("pid.vel_i", 1 / 3, 3.0, factor=True),
        Parameter("pid.att_gain", 1 / 3, 3.0, factor=True),
    ),
}


def _get(cfg: Config, key: str) -> Any:
    node: Any = cfg
    for part in key.split("."):
        node = getattr(node, part)
    return node


def check_tuning_seeds(seeds: Sequence[int]) -> None:
    """Raise ValueError if a seed is negative or one of the benchmark seeds."""
    if not seeds:
        raise ValueError("tuning needs at least one seed")
    if min(seeds) < 0:
        raise ValueError(f"seeds must be non-negative, got {min(seeds)}")
    overlap = sorted(set(seeds) & set(BENCHMARK_SEEDS))
    if overlap:
        raise ValueError(
            f"tuning seeds {overlap[0]}..{overlap[-1]} overlap the benchmark seeds "
            f"{BENCHMARK_SEEDS.start}..{BENCHMARK_SEEDS.stop - 1}: tune on seeds "
            f"{BENCHMARK_SEEDS.stop} or above (e.g. --first-seed {DEFAULT_FIRST_TUNING_SEED})"
        )


def score(figures: Sequence[dict[str, Any]]) -> float:
    """Mean over flights of time to target + 2 x RMS path error + 10 x saturated fraction."""
    return float(
        np.mean([
            f["time_to_target_s"] + 2.0 * f["rms_path_error_m"] + 10.0 * f["saturated_fraction"]
            for f in figures
        ])
    )  # fmt: skip


@dataclasses.dataclass
class Candidate:
    """One evaluated point: its config overrides and score (lower is better)."""

    overrides: dict[str, Any]
    score: float
    reached_fraction: float


@dataclasses.dataclass
class TuneResult:
    """The search's outcome: the best config, the base's and best's scores, every candidate."""

    controller: str
    best: Config
    best_overrides: dict[str, Any]
    best_score: float
    base_score: float
    candidates: list[Candidate]
    seeds: list[int]
    scenarios: list[str]
    flights: int

    def as_dict(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "best_overrides": _plain(self.best_overrides),
            "best_score": self.best_score,
            "base_score": self.base_score,
            "seeds": self.seeds,
            "scenarios": self.scenarios,
            "flights": self.flights,
            "candidates": [
                {**dataclasses.asdict(c), "overrides": _plain(c.overrides)} for c in self.candidates
            ],
        }


def _plain(over: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in over.items()}


def population_plan(evaluations: int, dims: int) -> tuple[int, int]:
    """(population size, generations after the first) for a budget of evaluations: a population
    of 4 x dims (at least 5, at most the budget), as many generations as the budget allows."""
    size = max(5, min(4 * dims, evaluations))
    return size, max(0, evaluations // size - 1)


def tune(
    base: Config,
    controller: str,
    scenarios: Sequence[Scenario],
    seeds: Sequence[int],
    executor: Executor,
    evaluations: int = 40,
    duration_s: float | None = None,
    search_seed: int = 0,
    progress: Progress | None = None,
) -> TuneResult:
    """Search SPACES[controller] on the tuning seeds; the best config and every candidate."""
    from scipy import optimize  # scipy is slow to import: only when a search runs

    if controller not in SPACES:
        raise ValueError(f"cannot tune {controller!r} (tunable: {', '.join(TUNABLE)})")
    check_tuning_seeds(seeds)
    if evaluations < 5:
        raise ValueError(f"evaluations must be at least 5, got {evaluations}")
    base = with_overrides(base, controller=controller)
    space = SPACES[controller]
    bounds = [p.bounds() for p in space]
    size, generations = population_plan(evaluations, len(space))
    total = size * (generations + 1) * len(scenarios) * len(seeds)
    init = _initial_population(space, base, size, search_seed)
    candidates: list[Candidate] = []
    flown = 0

    def overrides_of(x: np.ndarray) -> dict[str, Any]:
        return {p.key: p.value(float(v), base) for p, v in zip(space, x, strict=True)}

    def evaluate_all(xs: Sequence[np.ndarray]) -> list[float]:
        nonlocal flown
        overs = [overrides_of(np.asarray(x)) for x in xs]
        cfgs = [with_overrides(base, **o) for o in overs]
        tasks: list[FlightTask] = [
            (c, Flight(controller, sc, seed), duration_s)
            for c in cfgs
            for sc in scenarios
            for seed in seeds
        ]
        offset = flown

        def batch_progress(done: int, _n: int) -> None:
            if progress:
                progress(offset + done, total)

        figures = runner.run(tasks, batch_progress)
        flown += len(tasks)
        per = len(scenarios) * len(seeds)
        scores = []
        for k, o in enumerate(overs):
            mine = figures[k * per : (k + 1) * per]
            s = score(mine)
            scores.append(s)
            reached = float(np.mean([f["reached"] for f in mine]))
            candidates.append(Candidate(o, s, reached))
        return scores

    def mapper(_func: Callable[[np.ndarray], float], xs: Any) -> list[float]:
        return evaluate_all(list(xs))

    def single(x: np.ndarray) -> float:  # what DE would call without the mapper
        return evaluate_all([x])[0]

    with FlightRunner(executor) as runner:
        res = optimize.differential_evolution(
            single,
            bounds,
            maxiter=generations,
            init=init,
            rng=np.random.default_rng(search_seed),
            polish=False,
            updating="deferred",
            workers=mapper,
            tol=0.0,
            integrality=[p.integer for p in space],
        )
    best_over = overrides_of(np.asarray(res.x))
    best = with_overrides(base, **best_over)
    best_score = min(c.score for c in candidates)
    return TuneResult(
        controller=controller,
        best=best,
        best_overrides=best_over,
        best_score=best_score,
        base_score=candidates[0].score,
        candidates=candidates,
        seeds=list(seeds),
        scenarios=[sc.name for sc in scenarios],
        flights=flown,
    )


def _initial_population(
    space: Sequence[Parameter], base: Config, size: int, search_seed: int
) -> np.ndarray:
    """(size, dims): the base configuration first, then a seeded Latin hypercube."""
    from scipy.stats import qmc

    lo = np.array([p.bounds()[0] for p in space])
    hi = np.array([p.bounds()[1] for p in space])
    lhs = qmc.LatinHypercube(d=len(space), rng=np.random.default_rng(search_seed))
    pop = qmc.scale(lhs.random(size), lo, hi)
    pop[0] = [p.start(base) for p in space]
    for j, p in enumerate(space):
        if p.integer:  # DE wants integral starts for integral coordinates
            pop[:, j] = np.round(pop[:, j])
    return np.asarray(pop)


def profile_toml(result: TuneResult, header: Sequence[str] = ()) -> str:
    """The best configuration as a profile TOML (``offboard.config.to_toml``), with comments
    saying how it was found; ``fly --config`` and ``compare --config`` load it."""
    lines = [f"# {h}" for h in header]
    lines.append(
        f"# score {result.best_score:.4g} (base {result.base_score:.4g}) on seeds "
        f"{result.seeds[0]}..{result.seeds[-1]}, scenarios {', '.join(result.scenarios)}"
    )
    lines.append(
        "# tuned: " + ", ".join(f"{k} = {v}" for k, v in _plain(result.best_overrides).items())
    )
    return "\n".join(lines) + "\n" + to_toml(result.best)


__all__ = [
    "BENCHMARK_SEEDS",
    "SPACES",
    "Parameter",
    "TuneResult",
    "check_tuning_seeds",
    "profile_toml",
    "score",
    "tune",
]
