"""``offboard compare``: fly every controller on every scenario and seed headless; tabulate.

The command-line side: flags, the words on the terminal, the exit code. The work itself is in
``offboard.compare``.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

from offboard import plotting
from offboard.cli.args import (
    JSON_HELP,
    UsageError,
    add_model_arguments,
    config_from_args,
    positive_float,
    positive_int,
    seed,
    write_json_output,
)
from offboard.cli.progress import ProgressBar
from offboard.compare import (
    DEFAULT_EXECUTOR,
    EXECUTORS,
    Executor,
    SchedulerUnreachableError,
    format_paired,
    plot_paths,
    run_comparison,
)
from offboard.config import CONTROLLERS
from offboard.plots import PlotError
from offboard.sim.scenarios import SCENARIOS


def add_arguments(p: argparse.ArgumentParser) -> None:

    p.add_argument(
        "--controllers",
        default=",".join(CONTROLLERS),
        metavar="LIST",
        help=f"comma-separated controllers (default {','.join(CONTROLLERS)})",
    )
    p.add_argument(
        "--scenarios",
        default=",".join(SCENARIOS),
        metavar="LIST",
        help=f"comma-separated scenarios (default {','.join(SCENARIOS)})",
    )
    p.add_argument(
        "--seeds",
        type=positive_int,
        default=10,
        metavar="N",
        help="fly seeds first-seed .. first-seed + N - 1 (default 10)",
    )
    p.add_argument("--first-seed", type=seed, default=0, metavar="S", help="default 0")
    p.add_argument("--json", metavar="PATH|-", help=JSON_HELP)
    p.add_argument(
        "--plot",
        metavar="DIR",
        help="write DIR/paths_<scenario>.png and DIR/boxes_<scenario>.png (matplotlib)",
    )
    add_executor_arguments(p)
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="fly every scenario for S seconds instead of its own duration",
    )
    add_model_arguments(p, controller=False)
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")


def add_executor_arguments(p: argparse.ArgumentParser) -> None:
    """--jobs, --executor, --scheduler, --retries: where the flights run (compare and tune)."""
    p.add_argument(
        "--jobs",
        type=positive_int,
        default=1,
        metavar="J",
        help="flights in J parallel processes on this machine (default 1)",
    )
    p.add_argument(
        "--executor",
        choices=EXECUTORS,
        default=DEFAULT_EXECUTOR,
        help=f"with --jobs J > 1: process pool or local dask cluster (default {DEFAULT_EXECUTOR})",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:8786",
        help="send the flights to a running dask.distributed scheduler (overrides --jobs)",
    )
    p.add_argument(
        "--retries",
        type=int,
        default=2,
        metavar="R",
        help="on dask, retry a flight that raised R times (default 2)",
    )


def executor_from_args(args: argparse.Namespace) -> Executor:
    if args.retries < 0:
        raise UsageError(f"--retries must be 0 or more, got {args.retries}")
    scheduler = args.scheduler
    if scheduler is not None and not scheduler.strip():
        raise UsageError("--scheduler needs an address such as tcp://HOST:8786")
    return Executor(jobs=args.jobs, scheduler=scheduler, kind=args.executor, retries=args.retries)


def _names(text: str, known: dict[str, Any] | tuple[str, ...], what: str) -> list[str]:

    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UsageError(f"--{what} needs at least one name")
    for n in names:
        if n not in known:
            raise UsageError(f"unknown {what[:-1]} {n!r} (known: {', '.join(known)})")
    if len(set(names)) != len(names):
        raise UsageError(f"--{what} names one twice: {text!r}")
    return names


def scenario_names(text: str) -> list[str]:
    """The names of a --scenarios list, each known, none twice (UsageError otherwise)."""
    return _names(text, SCENARIOS, "scenarios")


NOT_REACHED = "not reached"
LEGEND = (
    "reached: seeds that came within 0.5 m of the target and stayed 1 s, of all seeds; "
    "t_mean / t_worst: mean and longest time to target over the seeds that reached, s "
    f"('{NOT_REACHED}': no seed did; t_worst is '{NOT_REACHED}' when any seed did not); "
    "rms_path: RMS distance from the reference curve, m; final: final distance to the "
    "target, m; thr_max: largest thrust command of any seed, 0..1; sat: fraction of commands "
    "at a limit; TV/s: total variation of the commands per second; ms: controller step, ms "
    "(rms_path, final, sat, TV/s and ms: means over the seeds)"
)


def format_table(
    results: dict[str, dict[str, Any]], per_seed: dict[str, dict[str, list[dict[str, Any]]]]
) -> str:
    """One row per scenario and controller, then the legend. Times to target are over the
    seeds that reached; a controller that never reached shows 'not reached', not the
    scenario's duration."""
    head = (
        f"{'scenario':9s} {'controller':10s} {'reached':>7s} {'t_mean':>11s} {'t_worst':>11s} "
        f"{'rms_path':>8s} {'final':>7s} {'thr_max':>7s} {'sat':>6s} {'TV/s':>7s} {'ms':>6s}"
    )
    lines = [head]
    scen = next(iter(results.values())).keys() if results else []
    for name in scen:
        for c, by_s in results.items():
            r = by_s[name]
            flights = per_seed.get(c, {}).get(name, [])
            times = [float(f["time_to_target_s"]) for f in flights if f["reached"]]
            n = len(flights)
            t_mean = f"{sum(times) / len(times):.2f}" if times else NOT_REACHED
            t_worst = f"{max(times):.2f}" if times and len(times) == n else NOT_REACHED
            lines.append(
                f"{name:9s} {c:10s} {f'{len(times)}/{n}':>7s} {t_mean:>11s} {t_worst:>11s} "
                f"{r['rms_path_error_m']['mean']:8.3f} {r['final_distance_m']['mean']:7.3f} "
                f"{r['max_thrust']['worst']:7.3f} {r['saturated_fraction']['mean']:6.3f} "
                f"{r['input_total_variation']['mean']:7.2f} {r['controller_step_ms']['mean']:6.2f}"
            )
    return "\n".join([*lines, *textwrap.wrap(LEGEND, 100)])


def run(args: argparse.Namespace) -> int:

    controllers = _names(args.controllers, CONTROLLERS, "controllers")
    scenarios = [SCENARIOS[n] for n in scenario_names(args.scenarios)]
    args.controller = None
    cfg = config_from_args(args)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    if args.plot and plotting.pyplot() is None:
        sys.stderr.write(f"offboard compare: {plotting.MISSING}: no plots will be written\n")
    executor = executor_from_args(args)
    t0 = time.perf_counter()
    progress = ProgressBar("offboard compare", "flights", args.quiet)
    try:
        comparison = run_comparison(
            cfg, controllers, scenarios, seeds, executor, args.duration, bool(args.plot), progress
        )
    except SchedulerUnreachableError as exc:
        progress.close()
        sys.stderr.write(f"offboard compare: error: {exc}\n")
        return 1
    progress.close()
    results, paths = comparison.results, comparison.paths
    out = {
        "seeds": seeds,
        "results": results,
        "paired_tests": comparison.paired,
        "per_seed": comparison.per_seed,
        "scenarios": {sc.name: sc.description for sc in scenarios},
        "duration_s": {sc.name: args.duration or sc.duration_s for sc in scenarios},
        "particles": cfg.filter.particles,
        "horizon": cfg.planner.horizon,
        "executor": executor.describe(),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    try:
        if args.json:
            write_json_output(args, out)
        written = (
            plot_paths(Path(args.plot), cfg, scenarios, paths, seeds[0], comparison.per_seed)
            if args.plot
            else []
        )
    except (OSError, PlotError) as exc:
        sys.stderr.write(f"offboard compare: error: cannot write output: {exc}\n")
        return 1
    if not args.quiet:
        print(f"{len(seeds)} seeds ({seeds[0]}..{seeds[-1]}), M={cfg.filter.particles}, "
              f"N_P={cfg.planner.horizon}, {out['wall_s']} s on {executor.describe()}")  # fmt: skip
        print(format_table(results, comparison.per_seed))
        print(format_paired(comparison.paired))
        for path in written:
            print(f"wrote {path}")
    return 0
