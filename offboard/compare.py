"""``offboard compare``: fly every controller on every scenario and seed headless; tabulate.

All controllers meet the same truth model, noise, gusts and lost samples for a seed (see
``simulate``). Per controller and scenario the JSON holds ``reached_fraction`` with its 95 %
Wilson ``reached_interval`` and, for every other figure, ``{"mean": .., "worst": ..,
"interval": [low, high]}`` over the seeds, worst being the largest value, interval the 95 %
bootstrap interval of the mean (``offboard.stats``); a seed that never reached counts the
scenario's duration as its time_to_target_s. Controllers are compared pairwise seed by seed
(Wilcoxon signed-rank) on PAIRED_FIGURES.

Each flight is a pure function ``fly(config, flight, duration)`` -> figures, run by an
``Executor``: in this process, a local process pool, a local dask cluster, or a running
dask.distributed cluster (``--scheduler``), with the same figures on each.
"""

from __future__ import annotations

import dataclasses
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from offboard import stats
from offboard.config import Config, with_overrides
from offboard.control.reference import Reference
from offboard.metrics import rms, saturated_fraction, total_variation_per_s
from offboard.sim.scenarios import Scenario
from offboard.simulate import SimResult, simulate

FIGURES = (
    "time_to_target_s",
    "rms_path_error_m",
    "final_distance_m",
    "max_thrust",
    "saturated_fraction",
    "input_total_variation",
    "controller_step_ms",
)
FIGURE_LABELS = {
    "time_to_target_s": "time to target s",
    "rms_path_error_m": "RMS path error m",
    "final_distance_m": "final distance m",
    "max_thrust": "max thrust",
    "saturated_fraction": "saturated fraction",
    "input_total_variation": "input TV /s",
    "controller_step_ms": "step ms",
}
"""The FIGURES as a table's column heads (docs/benchmarks.md, docs/realization.md)."""
PAIRED_FIGURES = ("time_to_target_s", "rms_path_error_m")
"""The figures compared between controllers seed by seed (Wilcoxon signed-rank)."""
PATH_STRIDE = 5  # keep every 5th truth sample of the paths that are plotted


@dataclasses.dataclass(frozen=True)
class Flight:
    """One headless flight to run: which controller, scenario and seed."""

    controller: str
    scenario: Scenario
    seed: int
    keep_path: bool = False


def reference_of(cfg: Config, scenario: Scenario) -> Reference:
    """The reference curve (eq. 27) from the scenario's start to its target."""
    return Reference.for_planner(
        np.asarray(scenario.start_ned_m, dtype=float),
        np.asarray(scenario.target_ned_m, dtype=float),
        cfg.planner,
    )


def flight_figures(result: SimResult, cfg: Config, scenario: Scenario) -> dict[str, Any]:
    """The figures of one flight (a value per name of FIGURES, plus ``reached``)."""
    s = result.summary
    sent = result.commands[result.sent]
    lo, hi = cfg.vehicle.input_limits
    duration = float(s["duration_s"])
    tt = s["time_to_target_s"]
    return {
        "reached": bool(s["reached"]),
        "time_to_target_s": float(tt) if s["reached"] else duration,
        "rms_path_error_m": rms(reference_of(cfg, scenario).distance(result.true_ned_m)),
        "final_distance_m": float(s["final_distance_m"]),
        "max_thrust": float(np.max(sent[:, 0])) if len(sent) else 0.0,
        "saturated_fraction": saturated_fraction(sent, lo, hi),
        "input_total_variation": total_variation_per_s(sent, duration),
        "controller_step_ms": float(np.mean(result.step_ms)) if result.step_ms.size else 0.0,
        "nan_commands": int(s["nan_commands"]),
    }


def fly(cfg: Config, flight: Flight, duration_s: float | None = None) -> dict[str, Any]:
    """Run one flight; its figures, and its path (T, 3) NED m when flight.keep_path."""
    sc = flight.scenario
    c = with_overrides(cfg, controller=flight.controller)
    result = simulate(
        c,
        sc.target_ned_m,
        seed=flight.seed,
        duration_s=duration_s or sc.duration_s,
        start_ned_m=sc.start_ned_m,
        world=sc.world,
    )
    out = flight_figures(result, c, sc)
    if flight.keep_path:
        out["path_ned_m"] = result.true_ned_m[::PATH_STRIDE].tolist()
    return out


FlightTask = tuple[Config, Flight, float | None]
"""The arguments of one call of ``fly``: everything a worker needs, picklable."""
Progress = Callable[[int, int], None]
"""``progress(done, total)``, called as flights finish."""
CONNECT_TIMEOUT_S = 10.0
"""How long to wait for the scheduler of --scheduler before giving up."""
EXECUTORS = ("pool", "dask")
DEFAULT_EXECUTOR = "pool"
"""What ``--jobs J`` (J > 1) runs on without ``--scheduler``: a process pool, measured faster
than a local dask cluster for small sweeps (docs/benchmarks.md, "Executors")."""


@dataclasses.dataclass(frozen=True)
class Executor:
    """Where the flights of a sweep run.

    scheduler: the address of a running dask.distributed scheduler (``tcp://HOST:8786``): the
    flights go to its workers. Otherwise jobs = 1 flies them in this process, and jobs > 1 in
    ``jobs`` processes on this machine: a process pool (kind "pool") or a dask LocalCluster on
    loopback (kind "dask"). On dask, a flight that raised is retried ``retries`` times, and the
    flights of a worker that died are rescheduled on the others by the scheduler
    (``distributed.scheduler.allowed-failures``, default 3 deaths per flight).
    """

    jobs: int = 1
    scheduler: str | None = None
    kind: str = DEFAULT_EXECUTOR
    retries: int = 2
    connect_timeout_s: float | None = None  # None: CONNECT_TIMEOUT_S

    def __post_init__(self) -> None:
        if self.jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {self.jobs}")
        if self.kind not in EXECUTORS:
            raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {self.kind!r}")

    @property
    def uses_dask(self) -> bool:
        return self.scheduler is not None or (self.jobs > 1 and self.kind == "dask")

    def describe(self) -> str:
        if self.scheduler is not None:
            return f"dask scheduler {self.scheduler}"
        if self.jobs == 1:
            return "1 process"
        return f"{self.jobs} {'local dask workers' if self.kind == 'dask' else 'processes'}"


class SchedulerUnreachableError(OSError):
    """The dask scheduler of --scheduler did not answer; the message says which and why."""


def _fly_task(task: FlightTask) -> dict[str, Any]:
    return fly(*task)


def longest_first(tasks: Sequence[FlightTask]) -> list[int]:
    """The indices of tasks, the longest flights (simulated seconds) first, else in order: a
    40 s flight started last would keep one worker busy alone at the end of a sweep."""
    return sorted(
        range(len(tasks)), key=lambda i: -(tasks[i][2] or tasks[i][1].scenario.duration_s)
    )


def run_flights(
    tasks: Sequence[FlightTask],
    executor: Executor | None = None,
    progress: Progress | None = None,
) -> list[dict[str, Any]]:
    """Fly every task on the executor; the figures in the order of tasks.

    Results stream back as they finish (``progress(done, total)`` after each); the figures of a
    task do not depend on where or in which order it ran (``fly`` is a pure function of its
    arguments, apart from the wall-clock ``controller_step_ms``).
    """
    with FlightRunner(executor or Executor()) as runner:
        return runner.run(tasks, progress)


class FlightRunner:
    """An executor's workers kept for several batches of flights (``offboard tune`` flies one
    batch per generation): ``with FlightRunner(ex) as r: r.run(tasks)``; closed on exit."""

    def __init__(self, executor: Executor) -> None:
        self.executor = executor
        self._pool: ProcessPoolExecutor | None = None
        self._client: Any = None
        self._cluster: Any = None

    def __enter__(self) -> FlightRunner:
        ex = self.executor
        if ex.uses_dask:
            import logging

            from distributed import Client, LocalCluster

            if ex.scheduler is not None:
                try:
                    timeout = ex.connect_timeout_s or CONNECT_TIMEOUT_S
                    self._client = Client(ex.scheduler, timeout=f"{timeout}s")
                except (OSError, TimeoutError) as exc:
                    raise SchedulerUnreachableError(
                        f"cannot reach dask scheduler {ex.scheduler}: {exc}"
                    ) from None
            else:
                self._cluster = LocalCluster(
                    n_workers=ex.jobs,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
                self._client = Client(self._cluster)
        elif ex.jobs > 1:
            self._pool = ProcessPoolExecutor(max_workers=ex.jobs)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._pool = self._client = self._cluster = None

    def run(
        self, tasks: Sequence[FlightTask], progress: Progress | None = None
    ) -> list[dict[str, Any]]:
        """Fly a batch; the figures in the order of tasks, progress called as each finishes."""
        figures: list[dict[str, Any] | None] = [None] * len(tasks)
        done = 0

        def finished(i: int, fig: dict[str, Any]) -> None:
            nonlocal done
            figures[i] = fig
            done += 1
            if progress:
                progress(done, len(tasks))

        if self._client is not None:
            from distributed import as_completed as dask_as_completed

            batch = uuid.uuid4().hex[:8]
            futures = {
                self._client.submit(
                    _fly_task, tasks[i], key=f"flight-{batch}-{i}", retries=self.executor.retries
                ): i
                for i in longest_first(tasks)
            }
            for fut in dask_as_completed(futures):
                finished(futures[fut], fut.result())
                fut.release()
        elif self._pool is not None:
            pool_futures = {self._pool.submit(_fly_task, tasks[i]): i for i in longest_first(tasks)}
            for pf in as_completed(pool_futures):
                finished(pool_futures[pf], pf.result())
        else:
            for i, task in enumerate(tasks):
                finished(i, _fly_task(task))
        return [f for f in figures if f is not None]


def aggregate(per_seed: list[dict[str, Any]], seed: int = stats.BOOTSTRAP_SEED) -> dict[str, Any]:
    """{reached_fraction, reached_interval, FIGURE: {mean, worst, interval}} over the seeds.

    reached_interval: 95 % Wilson interval of the fraction; interval: 95 % bootstrap interval of
    the mean (resampled with a generator seeded by ``seed``; None with one seed).
    """
    reached = [bool(f["reached"]) for f in per_seed]
    out: dict[str, Any] = {
        "reached_fraction": float(np.mean(reached)),
        "reached_interval": stats.reached_interval(sum(reached), len(reached)),
    }
    for name in FIGURES:
        values = np.array([f[name] for f in per_seed], dtype=float)
        out[name] = {
            "mean": float(np.mean(values)),
            "worst": float(np.max(values)),
            "interval": stats.mean_interval(values, seed),
        }
    return out


def paired_tests(
    per_seed: dict[str, dict[str, list[dict[str, Any]]]],
    figures: Sequence[str] = PAIRED_FIGURES,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Wilcoxon signed-rank test of every pair of controllers on the same seeds, per scenario.

    ``{scenario: {"A vs B": {figure: PairedTest.as_dict()}}}``; median_difference is A - B.
    """
    controllers = list(per_seed)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    scenarios = list(per_seed[controllers[0]]) if controllers else []
    for sc in scenarios:
        out[sc] = {}
        for i, a in enumerate(controllers):
            for b in controllers[i + 1 :]:
                fa, fb = per_seed[a][sc], per_seed[b][sc]
                if [f["seed"] for f in fa] != [f["seed"] for f in fb]:
                    raise ValueError(f"{a} and {b} were not flown on the same seeds in {sc}")
                out[sc][f"{a} vs {b}"] = {
                    name: stats.paired_wilcoxon(
                        [f[name] for f in fa], [f[name] for f in fb]
                    ).as_dict()
                    for name in figures
                }
    return out


@dataclasses.dataclass
class Comparison:
    """What a sweep gives: results[controller][scenario] (``aggregate``), per_seed figures in
    seed order (each with its ``seed``; no path), paired[scenario]["A vs B"][figure]
    (``paired_tests``) and paths[controller][scenario] (first seed, (T, 3) NED m, if kept)."""

    results: dict[str, dict[str, Any]]
    per_seed: dict[str, dict[str, list[dict[str, Any]]]]
    paired: dict[str, dict[str, dict[str, Any]]]
    paths: dict[str, dict[str, list[Any]]]


def run_comparison(
    cfg: Config,
    controllers: list[str],
    scenarios: list[Scenario],
    seeds: list[int],
    executor: Executor | int = 1,
    duration_s: float | None = None,
    keep_paths: bool = False,
    progress: Progress | None = None,
) -> Comparison:
    """Fly every controller on every scenario and seed on the executor (an int: that many local
    jobs on the default executor). Paths (first seed only) are kept when keep_paths."""
    ex = executor if isinstance(executor, Executor) else Executor(jobs=executor)
    flights = [
        Flight(c, sc, seed, keep_paths and seed == seeds[0])
        for c in controllers
        for sc in scenarios
        for seed in seeds
    ]
    figures = run_flights([(cfg, f, duration_s) for f in flights], ex, progress)
    results: dict[str, dict[str, Any]] = {}
    per_seed: dict[str, dict[str, list[dict[str, Any]]]] = {}
    paths: dict[str, dict[str, list[Any]]] = {}
    for c in controllers:
        results[c], per_seed[c] = {}, {}
        for sc in scenarios:
            mine = [(f, fig) for f, fig in zip(flights, figures, strict=True)
                    if f.controller == c and f.scenario.name == sc.name]  # fmt: skip
            rows = [{"seed": f.seed, **{k: v for k, v in fig.items() if k != "path_ned_m"}}
                    for f, fig in mine]  # fmt: skip
            per_seed[c][sc.name] = rows
            results[c][sc.name] = aggregate(rows)
            kept = [fig["path_ned_m"] for _, fig in mine if "path_ned_m" in fig]
            if kept:
                paths.setdefault(c, {})[sc.name] = kept[0]
    return Comparison(results, per_seed, paired_tests(per_seed), paths)


def format_paired(paired: dict[str, dict[str, dict[str, Any]]]) -> str:
    """One line per scenario, controller pair and paired figure: median difference and p."""
    lines = [f"paired Wilcoxon signed-rank (same seeds), * p < {stats.SIGNIFICANCE}:"]
    for sc, pairs in paired.items():
        for pair, by_fig in pairs.items():
            cells = [
                f"{name} {t['median_difference']:+.3g} p={t['p_value']:.3g}"
                + ("*" if t["significant"] else "")
                for name, t in by_fig.items()
            ]
            lines.append(f"  {sc:9s} {pair:20s} " + "  ".join(cells))
    return "\n".join(lines)


def plot_paths(
    directory: Path,
    cfg: Config,
    scenarios: list[Scenario],
    paths: dict[str, dict[str, list[Any]]],
    seed: int,
    per_seed: dict[str, dict[str, list[dict[str, Any]]]] | None = None,
) -> list[Path]:
    """Per scenario DIR/paths_<name>.png (top and side view of every controller's path, first
    seed) and, given per_seed, DIR/boxes_<name>.png (a box plot per figure over the seeds).

    Nothing when matplotlib is missing; ``offboard.plots.PlotError`` when a file cannot be
    written."""
    from offboard import plots

    if not plots.available():
        return []
    from offboard.plots.compare import boxes_figure, paths_figure
    from offboard.plots.output import save

    written: list[Path] = []
    for sc in scenarios:
        mine = {c: by_s[sc.name] for c, by_s in paths.items() if sc.name in by_s}
        ref = reference_of(cfg, sc).points()
        fig = paths_figure(sc.name, sc.start_ned_m, sc.target_ned_m, ref, mine, seed)
        written.append(save(fig, directory / f"paths_{sc.name}.png"))
        if per_seed:
            rows = {c: by_s[sc.name] for c, by_s in per_seed.items() if sc.name in by_s}
            fig = boxes_figure(sc.name, rows, FIGURES)
            written.append(save(fig, directory / f"boxes_{sc.name}.png"))
    return written
