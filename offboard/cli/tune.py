"""``offboard tune``: search a controller's parameters on tuning seeds; write a profile TOML.

The command-line side; the search itself is in ``offboard.tune`` (differential evolution over
candidates x scenarios x seeds, flown on the same executors as ``offboard compare``).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from offboard.cli.args import (
    UsageError,
    config_from_args,
    positive_float,
    positive_int,
    write_json_output,
)
from offboard.cli.compare import add_executor_arguments, executor_from_args, scenario_names
from offboard.cli.progress import ProgressBar
from offboard.compare import SchedulerUnreachableError
from offboard.sim.scenarios import SCENARIOS
from offboard.tune import (
    DEFAULT_FIRST_TUNING_SEED,
    SPACES,
    TUNABLE,
    check_tuning_seeds,
    profile_toml,
    tune,
)

DEFAULT_SCENARIOS = "paper,wind,mismatch"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", choices=TUNABLE, default="improved", help="default improved")
    p.add_argument(
        "--scenarios",
        default=DEFAULT_SCENARIOS,
        metavar="LIST",
        help=f"comma-separated scenarios to score on (default {DEFAULT_SCENARIOS})",
    )
    p.add_argument(
        "--seeds",
        type=positive_int,
        default=3,
        metavar="N",
        help="tune on seeds first-seed .. first-seed + N - 1 (default 3)",
    )
    p.add_argument(
        "--first-seed",
        type=int,
        default=DEFAULT_FIRST_TUNING_SEED,
        metavar="S",
        help=f"default {DEFAULT_FIRST_TUNING_SEED}; the benchmark seeds 0..9 are refused",
    )
    p.add_argument(
        "--evaluations",
        type=positive_int,
        default=40,
        metavar="E",
        help="candidates to fly, at least 5 (default 40; each flies scenarios x seeds)",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="fly every scenario for S seconds instead of its own duration",
    )
    p.add_argument("--search-seed", type=int, default=0, metavar="K", help="default 0")
    p.add_argument("--config", metavar="FILE.toml", help="the configuration to start from")
    p.add_argument("--out", required=True, metavar="PROFILE.toml", help="write the best here")
    p.add_argument(
        "--json",
        metavar="PATH|-",
        help="write every candidate and its score as JSON (- for stdout)",
    )
    add_executor_arguments(p)
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")


def run(args: argparse.Namespace) -> int:
    scenarios = [SCENARIOS[n] for n in scenario_names(args.scenarios)]
    if args.evaluations < 5:
        raise UsageError(f"--evaluations must be at least 5, got {args.evaluations}")
    if args.search_seed < 0:
        raise UsageError(f"--search-seed must be non-negative, got {args.search_seed}")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    try:
        check_tuning_seeds(seeds)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    wanted = args.controller
    args.controller = None  # config_from_args must not override; tune sets it
    base = config_from_args(args)
    executor = executor_from_args(args)
    progress = ProgressBar("offboard tune", "flights", args.quiet)
    t0 = time.perf_counter()
    try:
        result = tune(
            base,
            wanted,
            scenarios,
            seeds,
            executor,
            evaluations=args.evaluations,
            duration_s=args.duration,
            search_seed=args.search_seed,
            progress=progress,
        )
    except SchedulerUnreachableError as exc:
        progress.close()
        sys.stderr.write(f"offboard tune: error: {exc}\n")
        return 1
    progress.close()
    wall = time.perf_counter() - t0
    command = (
        f"offboard tune --controller {wanted} --scenarios {args.scenarios} --seeds {args.seeds} "
        f"--first-seed {args.first_seed} --evaluations {args.evaluations} "
        f"--search-seed {args.search_seed}"
        + (f" --duration {args.duration}" if args.duration else "")
        + (f" --config {shlex.quote(args.config)}" if args.config else "")
    )
    text = profile_toml(result, header=[f"written by: {command}"])
    try:
        Path(args.out).write_text(text, encoding="utf-8")
        if args.json:
            data = {**result.as_dict(), "wall_s": round(wall, 1)}
            write_json_output(args, data)
    except OSError as exc:
        sys.stderr.write(f"offboard tune: error: cannot write output: {exc}\n")
        return 1
    if not args.quiet:
        keys = ", ".join(p.key for p in SPACES[wanted])
        print(f"tuned {wanted} ({keys}) on seeds {seeds[0]}..{seeds[-1]} x "
              f"{', '.join(sc.name for sc in scenarios)}: {len(result.candidates)} candidates, "
              f"{result.flights} flights, {wall:.1f} s on {executor.describe()}")  # fmt: skip
        print(f"score {result.best_score:.4g} (the starting configuration: "
              f"{result.base_score:.4g}; lower is better)")  # fmt: skip
        for k, v in result.best_overrides.items():
            print(f"  {k} = {list(v) if isinstance(v, tuple) else v}")
        print(f"wrote {args.out} (load it with --config)")
    return 0
