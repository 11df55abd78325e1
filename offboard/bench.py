"""``offboard bench``: wall-clock time of one full controller step (filter update + plan).

A figure, not a test: it prints the median and 99th percentile per particle count and writes
``{"controller_step_ms": {"20": {"p50": .., "p99": ..}, ...}}`` for the default controller, plus
the same per controller under ``by_controller``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from offboard.config import CONTROLLERS, Config, with_overrides
from offboard.controller import make_controller
from offboard.interfaces import Observation
from offboard.metrics import percentiles_ms

PARTICLE_COUNTS = (20, 100, 1000, 4000)


def time_controller_step(
    cfg: Config, particles: int, repetitions: int, warmup: int = 10, seed: int = 0
) -> dict[str, float | None]:
    """p50/p99 in ms of OffboardController.update on a hovering vehicle's noisy samples."""
    cfg = with_overrides(cfg, **{"filter.particles": particles})
    ctrl = make_controller(cfg, np.array([20.0, 0.0, -5.0]), seed)
    rng = np.random.default_rng(seed + 1)
    samples = []
    for k in range(warmup + repetitions):
        obs = Observation(
            t_s=k * cfg.dt_s,
            pos_ned_m=rng.normal(0.0, 0.03, 3),
            euler_rad=rng.normal(0.0, 0.01, 3),
            rates_frd_rad_s=rng.normal(0.0, 0.01, 3),
        )
        t0 = time.perf_counter()
        ctrl.update(obs)
        if k >= warmup:
            samples.append((time.perf_counter() - t0) * 1e3)
    return percentiles_ms(np.array(samples))


def add_arguments(p: argparse.ArgumentParser) -> None:
    from offboard.cli import positive_int

    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (noisier figures)")
    p.add_argument(
        "--particles", metavar="M,M,...", help="particle counts (default 20,100,1000,4000)"
    )
    p.add_argument("--horizon", type=positive_int, default=40, help="N_P (default 40)")
    p.add_argument(
        "--controller",
        choices=(*CONTROLLERS, "all"),
        default="all",
        help="which planner to time (default all; the JSON's top level is the configured default)",
    )


def run(args: argparse.Namespace) -> int:
    from offboard.cli import UsageError

    counts = PARTICLE_COUNTS
    if args.particles:
        try:
            counts = tuple(int(c) for c in args.particles.split(","))
        except ValueError:
            raise UsageError(
                f"--particles expects integers like 20,100, got {args.particles!r}"
            ) from None
        if not counts or min(counts) < 1:
            raise UsageError("--particles expects positive integers")
    base = with_overrides(Config(), **{"planner.horizon": args.horizon})
    controllers = CONTROLLERS if args.controller == "all" else (args.controller,)
    by_controller: dict[str, dict[str, Any]] = {}
    for name in controllers:
        cfg = with_overrides(base, controller=name)
        by_controller[name] = {}
        for m in counts:
            reps = _repetitions(m, args.quick)
            fig = time_controller_step(cfg, m, reps)
            by_controller[name][str(m)] = fig
            print(f"{name:9s} M={m:5d} N_P={args.horizon}: p50 {fig['p50']:7.2f} ms  "
                  f"p99 {fig['p99']:7.2f} ms  ({reps} steps)", flush=True)  # fmt: skip
    default = base.controller if base.controller in by_controller else controllers[0]
    out = {
        "controller_step_ms": by_controller[default],
        "controller": default,
        "by_controller": by_controller,
        "horizon": args.horizon,
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
        },
    }
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        except OSError as exc:
            sys.stderr.write(f"offboard bench: error: cannot write {args.json}: {exc}\n")
            return 1
    return 0


def _repetitions(m: int, quick: bool) -> int:
    full = 300 if m <= 100 else 100 if m <= 1000 else 40
    return max(10, full // 5) if quick else full
