"""``offboard compare``: fly every controller on every scenario and seed headless; tabulate.

All controllers meet the same truth model, noise, gusts and lost samples for a seed (see
``simulate``). Per controller and scenario the JSON holds ``reached_fraction`` and, for every
other figure, ``{"mean": .., "worst": ..}`` over the seeds, worst being the largest value; a seed
that never reached counts the scenario's duration as its time_to_target_s.
"""

from __future__ import annotations

import dataclasses
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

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


def _fly_task(task: tuple[Config, Flight, float | None]) -> dict[str, Any]:
    return fly(*task)


def aggregate(per_seed: list[dict[str, Any]]) -> dict[str, Any]:
    """{reached_fraction, FIGURE: {mean, worst}} over the seeds' figures."""
    out: dict[str, Any] = {
        "reached_fraction": float(np.mean([f["reached"] for f in per_seed])),
    }
    for name in FIGURES:
        values = np.array([f[name] for f in per_seed], dtype=float)
        out[name] = {"mean": float(np.mean(values)), "worst": float(np.max(values))}
    return out


def run_comparison(
    cfg: Config,
    controllers: list[str],
    scenarios: list[Scenario],
    seeds: list[int],
    jobs: int = 1,
    duration_s: float | None = None,
    keep_paths: bool = False,
    progress: Any = None,
) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, list[Any]]]]:
    """Fly everything; (results[controller][scenario], paths[controller][scenario]).

    Paths (first seed only) are kept when keep_paths. ``progress(done, total)`` is called as
    flights finish.
    """
    flights = [
        Flight(c, sc, seed, keep_paths and seed == seeds[0])
        for c in controllers
        for sc in scenarios
        for seed in seeds
    ]
    tasks = [(cfg, f, duration_s) for f in flights]
    figures: list[dict[str, Any]] = []
    if jobs <= 1:
        for i, task in enumerate(tasks):
            figures.append(_fly_task(task))
            if progress:
                progress(i + 1, len(tasks))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for i, fig in enumerate(pool.map(_fly_task, tasks)):
                figures.append(fig)
                if progress:
                    progress(i + 1, len(tasks))
    results: dict[str, dict[str, Any]] = {}
    paths: dict[str, dict[str, list[Any]]] = {}
    for c in controllers:
        results[c] = {}
        for sc in scenarios:
            mine = [fig for f, fig in zip(flights, figures, strict=True)
                    if f.controller == c and f.scenario.name == sc.name]  # fmt: skip
            results[c][sc.name] = aggregate(mine)
            kept = [fig["path_ned_m"] for fig in mine if "path_ned_m" in fig]
            if kept:
                paths.setdefault(c, {})[sc.name] = kept[0]
    return results, paths


def format_table(results: dict[str, dict[str, Any]]) -> str:
    """A plain-text table: one row per scenario and controller."""
    head = (
        f"{'scenario':9s} {'controller':10s} {'reached':>7s} {'t_mean':>7s} {'t_worst':>7s} "
        f"{'rms_path':>8s} {'final':>7s} {'thr_max':>7s} {'sat':>6s} {'TV/s':>7s} {'ms':>6s}"
    )
    lines = [head]
    scen = next(iter(results.values())).keys() if results else []
    for name in scen:
        for c, by_s in results.items():
            r = by_s[name]
            lines.append(
                f"{name:9s} {c:10s} {r['reached_fraction']:7.2f} "
                f"{r['time_to_target_s']['mean']:7.2f} {r['time_to_target_s']['worst']:7.2f} "
                f"{r['rms_path_error_m']['mean']:8.3f} {r['final_distance_m']['mean']:7.3f} "
                f"{r['max_thrust']['worst']:7.3f} {r['saturated_fraction']['mean']:6.3f} "
                f"{r['input_total_variation']['mean']:7.2f} {r['controller_step_ms']['mean']:6.2f}"
            )
    return "\n".join(lines)


def plot_paths(
    directory: Path,
    cfg: Config,
    scenarios: list[Scenario],
    paths: dict[str, dict[str, list[Any]]],
    seed: int,
) -> list[Path]:
    """One PNG per scenario: top view and altitude of every controller's path (first seed)."""
    from offboard import plotting

    plt = plotting.pyplot()
    if plt is None:
        return []
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for sc in scenarios:
        fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
        ref = reference_of(cfg, sc).points()
        ax[0].plot(ref[:, 1], ref[:, 0], "k:", lw=1, label="reference (eq. 27)")
        ax[1].plot(np.hypot(ref[:, 0], ref[:, 1]), -ref[:, 2], "k:", lw=1, label="reference")
        for c, by_s in paths.items():
            if sc.name not in by_s:
                continue
            p = np.asarray(by_s[sc.name])
            ax[0].plot(p[:, 1], p[:, 0], lw=1.2, label=c)
            along = np.hypot(p[:, 0] - sc.start_ned_m[0], p[:, 1] - sc.start_ned_m[1])
            ax[1].plot(along, -p[:, 2], lw=1.2, label=c)
        t = sc.target_ned_m
        ax[0].plot(t[1], t[0], "r*", ms=12, label="target")
        ax[1].plot(math.hypot(t[0] - sc.start_ned_m[0], t[1] - sc.start_ned_m[1]), -t[2],
                   "r*", ms=12)  # fmt: skip
        ax[0].set(xlabel="east [m]", ylabel="north [m]", title=f"{sc.name}: top view")
        ax[0].axis("equal")
        ax[1].set(xlabel="horizontal distance from start [m]", ylabel="altitude -d [m]",
                  title=f"{sc.name}: altitude, seed {seed}")  # fmt: skip
        ax[0].legend(fontsize=8)
        fig.tight_layout()
        path = directory / f"paths_{sc.name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written
