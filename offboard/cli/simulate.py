"""``offboard simulate``: fly the controller core headless against the model.

The command-line side: flags, the words on the terminal, the exit code. The work itself is in
``offboard.simulate``.
"""

from __future__ import annotations

import argparse
import sys

from offboard.cli.args import (
    JSON_HELP,
    add_model_arguments,
    config_from_args,
    parse_vec3,
    positive_float,
    seed,
    write_json_output,
)
from offboard.config import PAPER_TARGET_NED_M
from offboard.simulate import simulate, write_csv


def add_arguments(p: argparse.ArgumentParser) -> None:

    p.add_argument(
        "--target",
        type=parse_vec3,
        default=PAPER_TARGET_NED_M,
        metavar="N,E,D",
        help="target in local NED metres (default: the paper's 20,0,-5)",
    )
    p.add_argument(
        "--start",
        type=parse_vec3,
        default=(0.0, 0.0, 0.0),
        metavar="N,E,D",
        help="start position in local NED metres (default: the origin)",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of truth and controller (default 0)")
    p.add_argument(
        "--duration",
        type=positive_float,
        default=20.0,
        metavar="SECONDS",
        help="simulated seconds to fly (default 20)",
    )
    add_model_arguments(p)
    p.add_argument("--json", metavar="PATH|-", help=JSON_HELP)
    p.add_argument("--csv", metavar="PATH", help="write the time series as CSV")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    result = simulate(cfg, args.target, args.seed, args.duration, args.start)
    s = result.summary
    try:
        if args.json:
            write_json_output(args, s)
        if args.csv:
            write_csv(result, args.csv)
    except OSError as exc:
        sys.stderr.write(f"offboard simulate: error: cannot write output: {exc}\n")
        return 1
    if not args.quiet:
        tt = s["time_to_target_s"]
        policy = "cascaded PID" if s["controller"] == "pid" else f"{s['controller']} PF-MPC"
        sizes = f"M={s['particles']}"
        if s["controller"] != "pid":
            sizes += f", N_P={s['horizon']}"
        print(
            f"{policy}, target {tuple(s['target_ned_m'])} NED m, seed {s['seed']}, {sizes}: "
            f"{'reached' if s['reached'] else 'NOT reached'}"
            + (f" at {tt:.2f} s" if tt is not None else "")
            + f", final distance {s['final_distance_m']:.3f} m, thrust "
            f"[{s['min_thrust']:.3f}, {s['max_thrust']:.3f}], step p50 "
            f"{s['controller_step_ms']['p50']:.2f} ms p99 {s['controller_step_ms']['p99']:.2f} ms"
        )
    return 0
