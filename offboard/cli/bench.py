"""``offboard bench``: time one controller step for several particle counts.

The command-line side: flags, the words on the terminal, the exit code. The work itself is in
``offboard.bench``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from typing import Any

import numpy as np

from offboard.bench import PARTICLE_COUNTS, repetitions, time_controller_step
from offboard.cli.args import UsageError, config_tables, positive_int, write_json_output
from offboard.config import CONTROLLERS, Config, ConfigError, config_from_dict, with_overrides
from offboard.platform_info import backend_fallback, fingerprint, software_fma_note


def make_policy_backend(cfg: Config) -> str:
    """The backend the controller built from cfg actually runs (pid: numpy)."""
    from offboard.controller import make_controller

    return make_controller(cfg, np.zeros(3), 0).backend


def add_arguments(p: argparse.ArgumentParser) -> None:

    p.add_argument("--json", metavar="PATH|-", help="write the figures as JSON (- for stdout)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (noisier figures)")
    p.add_argument(
        "--particles", metavar="M,M,...", help="particle counts (default 20,100,1000,4000)"
    )
    p.add_argument("--horizon", type=positive_int, default=40, help="N_P (default 40)")
    p.add_argument(
        "--config",
        metavar="FILE.toml",
        help='controller configuration to time (for example [latency] mode = "off")',
    )
    p.add_argument(
        "--controller",
        choices=(*CONTROLLERS, "all"),
        default="all",
        help="which planner to time (default all; the JSON's top level is the configured default)",
    )


def run(args: argparse.Namespace) -> int:

    counts: tuple[int, ...] = PARTICLE_COUNTS
    if args.particles:
        try:
            counts = tuple(int(c) for c in args.particles.split(","))
        except ValueError:
            raise UsageError(
                f"--particles expects integers like 20,100, got {args.particles!r}"
            ) from None
        if not counts or min(counts) < 1:
            raise UsageError("--particles expects positive integers")
    base = Config()
    try:
        for table in config_tables(args):
            base = config_from_dict(table, base)
        base = with_overrides(base, **{"planner.horizon": args.horizon})
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    controllers = CONTROLLERS if args.controller == "all" else (args.controller,)
    fallback = next(
        (why for name in controllers if (why := backend_fallback(base.backend, name))), None
    )
    if fallback is not None:
        sys.stderr.write(f"offboard bench: warning: {fallback}\n")
    elif base.backend == "numba" and (note := software_fma_note()) is not None:
        sys.stderr.write(f"offboard bench: warning: {note}\n")
    by_controller: dict[str, dict[str, Any]] = {}
    for name in controllers:
        cfg = with_overrides(base, controller=name)
        by_controller[name] = {}
        for m in counts:
            reps = repetitions(m, args.quick)
            fig: dict[str, Any] = dict(time_controller_step(cfg, m, reps))
            backend = make_policy_backend(cfg)
            fig["backend"] = backend
            if backend != "numpy":
                # The numpy reference, timed in the same run: the figure is the ratio.
                ref = time_controller_step(with_overrides(cfg, backend="numpy"), m, reps)
                fig["numpy_p50"] = ref["p50"]
                fig["numpy_cpu_p50"] = ref["cpu_p50"]
                fig["speedup_vs_numpy"] = (
                    ref["p50"] / fig["p50"] if ref["p50"] and fig["p50"] else None
                )
                fig["cpu_speedup_vs_numpy"] = (
                    ref["cpu_p50"] / fig["cpu_p50"] if ref["cpu_p50"] and fig["cpu_p50"] else None
                )
            by_controller[name][str(m)] = fig
            ratio = (
                f"  numpy {fig['numpy_p50']:7.2f} ms  x{fig['speedup_vs_numpy']:.1f}"
                f"  (cpu {fig['numpy_cpu_p50']:7.2f} ms  x{fig['cpu_speedup_vs_numpy']:.1f})"
                if "numpy_p50" in fig
                else ""
            )
            print(f"{name:9s} M={m:5d} N_P={args.horizon} [{backend}]: p50 {fig['p50']:7.2f} ms  "
                  f"p99 {fig['p99']:7.2f} ms  cpu {fig['cpu_p50']:7.2f} ms  ({reps} steps){ratio}",
                  flush=True)  # fmt: skip
    default = base.controller if base.controller in by_controller else controllers[0]
    out = {
        "controller_step_ms": by_controller[default],
        "controller": default,
        "by_controller": by_controller,
        "horizon": args.horizon,
        "config_file": args.config,
        # what the default controller's rows ran on (each row names its own), and why not
        # the compiled kernels when they were asked for and the numpy reference ran
        "backend": by_controller[default][str(counts[0])]["backend"],
        "backend_fallback": backend_fallback(base.backend, default),
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "fingerprint": fingerprint(base.backend, default),
        },
    }
    if args.json:
        try:
            write_json_output(args, out)
        except OSError as exc:
            sys.stderr.write(f"offboard bench: error: cannot write {args.json}: {exc}\n")
            return 1
    return 0
