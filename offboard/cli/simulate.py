"""``offboard simulate``: fly the controller core headless against the model.

The command-line side: flags, the words on the terminal, the exit code. The work itself is in
``offboard.simulate``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from offboard.cli.args import (
    JSON_HELP,
    UsageError,
    add_model_arguments,
    config_from_args,
    parse_vec3,
    positive_float,
    seed,
    write_json_output,
)
from offboard.config import PAPER_TARGET_NED_M
from offboard.plots.output import plot_simulation
from offboard.simulate import MODELS, simulate, write_csv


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
    p.add_argument(
        "--model",
        choices=MODELS,
        default="full",
        help="full: the quadcopter flown by thrust and body rates (default); paper-linear: "
        "research mode, the paper's literal reading, u = [a; alpha] random walks on the linear "
        "model of eqs. 12-14 against a point-mass truth (with --controller paper)",
    )
    p.add_argument(
        "--paper-linear-config",
        metavar="FILE.toml",
        help="--model paper-linear: the readings of the paper's open choices "
        "(offboard.control.paper_literal.PaperLiteralConfig fields)",
    )
    p.add_argument("--json", metavar="PATH|-", help=JSON_HELP)
    p.add_argument("--csv", metavar="PATH", help="write the time series as CSV")
    p.add_argument(
        "--plot",
        metavar="DIR",
        help="write DIR/simulate_flight.png and DIR/simulate_commands.png (needs matplotlib)",
    )
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    if args.model == "paper-linear":
        return run_paper_linear(args)
    if args.paper_linear_config:
        raise UsageError("--paper-linear-config is for --model paper-linear")
    cfg = config_from_args(args)
    result = simulate(cfg, args.target, args.seed, args.duration, args.start)
    s = result.summary
    if not _write_outputs(args, s, lambda path: write_csv(result, path)):
        return 1
    note = plot_simulation(Path(args.plot), result, cfg) if args.plot else None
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
        if note:
            print(note)
    return 0


def _write_outputs(
    args: argparse.Namespace, summary: dict[str, Any], csv: Callable[[str], object]
) -> bool:
    """--json and --csv; False (said in one line) when one cannot be written."""
    try:
        if args.json:
            write_json_output(args, summary)
        if args.csv:
            csv(args.csv)
    except OSError as exc:
        sys.stderr.write(f"offboard simulate: error: cannot write output: {exc}\n")
        return False
    return True


def run_paper_linear(args: argparse.Namespace) -> int:
    """``--model paper-linear``: the literal PF-MPC; Fig. 4 at k = 10, 100, 200 with --plot."""
    from offboard.config import ConfigError
    from offboard.control.paper_literal import PaperLiteralConfig, load_literal_config
    from offboard.plots import PlotError
    from offboard.plots.output import note, save
    from offboard.sim.paper_linear import CLOSE_M, write_literal_csv
    from offboard.simulate import FIG4_STEPS, simulate_paper_linear_ned

    if getattr(args, "controller", None) not in (None, "paper"):
        raise UsageError("--model paper-linear flies only --controller paper")
    if args.config or getattr(args, "profile", None):
        raise UsageError(
            "--model paper-linear takes --paper-linear-config FILE.toml, not --config/--profile"
        )
    try:
        lit = (
            load_literal_config(args.paper_linear_config)
            if args.paper_linear_config
            else PaperLiteralConfig()
        )
        over = {k: v for k, v in (("particles", args.particles), ("horizon", args.horizon)) if v}
        lit = dataclasses.replace(lit, **over)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    steps = round(args.duration / lit.dt_s)
    keep = tuple(k for k in (*FIG4_STEPS, steps - 1) if k < steps)
    r = simulate_paper_linear_ned(lit, args.target, args.seed, args.duration, args.start, keep)
    s = r.summary
    if not _write_outputs(args, s, lambda path: write_literal_csv(r, path)):
        return 1
    plot_line = None
    if args.plot:
        from offboard.plots.paper_linear import fig4_figure

        try:
            fig = fig4_figure(r, keep, lit.reference_ts_m)
            plot_line = note([save(fig, Path(args.plot) / "paper_linear_fig4.png")])
        except PlotError as exc:
            plot_line = f"plot: not written: {exc}"
    if not args.quiet:
        close = s[f"within_{CLOSE_M:g}_m"]
        print(
            f"paper's literal reading (linear model, point-mass truth), target "
            f"{tuple(s['target_ned_m'])} NED m, seed {s['seed']}, M={s['particles']}, "
            f"N_P={s['horizon']}: closest {s['closest_m']:.3f} m at {s['closest_t_s']:.2f} s "
            f"({'within' if close else 'not within'} {CLOSE_M:g} m), distance at k = 200 "
            f"{s['distance_at_k200_m']:.2f} m, final {s['final_distance_m']:.2f} m after "
            f"{s['duration_s']:g} s"
        )
        if plot_line:
            print(plot_line)
    return 0
