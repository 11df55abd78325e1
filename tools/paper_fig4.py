"""Fig. 4 of the paper in its own setting, and which readings of its open choices matter.

    python tools/paper_fig4.py [--seeds 10] [--duration 5] [--jobs 1] [--img docs/img]
                               [--table PATH.md] [--json PATH.json]

Flies ``offboard simulate --model paper-linear`` (the literal PF-MPC: u = [a; alpha] random
walks on the linear model of eqs. 12-14 against a point-mass truth) for seeds 0..N-1 under each
reading of the paper's open choices (one changed at a time from the baseline), prints a
Markdown table per reading (how many seeds came within 0.25 m, closest approach, its time, the
distance at k = 200 where Fig. 4 stops, the final distance), and draws
IMG/paper_linear_fig4.png (seed 0, k = 10, 100, 200 and beyond) and
IMG/paper_linear_distance.png (distance over time, every seed, baseline).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from offboard.control.paper_literal import PaperLiteralConfig
from offboard.sim.paper_linear import CLOSE_M, simulate_paper_linear

BASE = PaperLiteralConfig()
READINGS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("baseline: N-bar_T = 0.5 M, terminal position, Sigma_u variance per step, T_s = 3 m", {}),
    ("no resampling inside the horizon (N-bar_T = 0)", {"horizon_resample_threshold": 0.0}),
    ("resampling at every horizon step (N-bar_T = M)", {"horizon_resample_threshold": 1.0}),
    ("terminal term includes velocity", {"terminal": "state"}),
    ("Sigma_u a variance per second (x Delta per step)", {"input_var_unit": "second"}),
    ("Sigma_u standard deviations per step", {"input_var_unit": "std"}),
    ("T_s = 1 m", {"reference_ts_m": 1.0}),
    ("T_s = 10 m", {"reference_ts_m": 10.0}),
    ("eq. 27 held flat behind the start", {"clamp_behind_start": True}),
    (
        "eq. 27 held flat behind the start, no resampling inside the horizon",
        {"clamp_behind_start": True, "horizon_resample_threshold": 0.0},
    ),
    (
        "terminal with velocity and Sigma_u per second",
        {"terminal": "state", "input_var_unit": "second"},
    ),
)
FIG4_STEPS = (10, 100, 200, 300, 499)


def one(task: tuple[int, dict[str, Any], int, float]) -> dict[str, Any]:
    reading, over, seed, duration = task
    r = simulate_paper_linear(dataclasses.replace(BASE, **over), seed=seed, duration_s=duration)
    s = r.summary
    return {"reading": reading, "seed": seed, **{k: v for k, v in s.items() if k != "config"}}


def table(rows: list[dict[str, Any]], seeds: int, duration: float) -> str:
    key = f"within_{CLOSE_M:g}_m"
    head = (
        f"| reading | within {CLOSE_M:g} m | closest m (median, min-max) | at s (median) "
        f"| distance at k = 200, m (median) | final distance at {duration:g} s, m (median) |\n"
        "|---|---|---|---|---|---|"
    )
    lines = [head]
    for i, (name, _) in enumerate(READINGS):
        mine = [r for r in rows if r["reading"] == i]
        c = np.array([r["closest_m"] for r in mine])
        t = np.array([r["closest_t_s"] for r in mine])
        k200 = np.array([r["distance_at_k200_m"] for r in mine])
        fin = np.array([r["final_distance_m"] for r in mine])
        lines.append(
            f"| {name} | {sum(r[key] for r in mine)} of {len(mine)} | {np.median(c):.2f} "
            f"({c.min():.2f}-{c.max():.2f}) | {np.median(t):.2f} | {np.median(k200):.1f} "
            f"| {np.median(fin):.1f} |"
        )
    return "\n".join(lines)


def per_seed(rows: list[dict[str, Any]], reading: int) -> str:
    """The baseline seed by seed."""
    lines = [
        "| seed | closest m | at s | within 0.25 m | at k = 200, m | final m |",
        "|---|---|---|---|---|---|",
    ]
    for r in sorted((r for r in rows if r["reading"] == reading), key=lambda r: r["seed"]):
        lines.append(
            f"| {r['seed']} | {r['closest_m']:.3f} | {r['closest_t_s']:.2f} "
            f"| {'yes' if r[f'within_{CLOSE_M:g}_m'] else 'no'} | {r['distance_at_k200_m']:.1f} "
            f"| {r['final_distance_m']:.1f} |"
        )
    return "\n".join(lines)


def figures(img: Path, duration: float, seeds: int) -> list[Path]:
    from offboard.plots.output import save
    from offboard.plots.paper_linear import distance_figure, fig4_figure

    steps = tuple(k for k in FIG4_STEPS if k < round(duration / BASE.dt_s))
    r0 = simulate_paper_linear(BASE, seed=0, duration_s=duration, keep_plans=steps)
    out = [
        save(
            fig4_figure(
                r0,
                steps,
                BASE.reference_ts_m,
                "the paper's literal PF-MPC on the linear model, seed 0 (Fig. 4 shows k <= 200)",
            ),
            img / "paper_linear_fig4.png",
        )
    ]
    runs = [simulate_paper_linear(BASE, seed=s, duration_s=duration) for s in range(seeds)]
    out.append(
        save(
            distance_figure(
                runs, CLOSE_M, f"literal PF-MPC, baseline reading, seeds 0-{seeds - 1}"
            ),
            img / "paper_linear_distance.png",
        )
    )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--duration", type=float, default=5.0, help="simulated s (default 5: k <= 500)")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--img", default="docs/img", help="where the PNGs go (default docs/img)")
    p.add_argument("--table", help="also write the Markdown tables here")
    p.add_argument("--json", help="write every run's figures as JSON")
    p.add_argument("--no-plots", action="store_true")
    a = p.parse_args(argv)
    if a.seeds < 1 or a.duration <= 0 or a.jobs < 1:
        p.error("--seeds, --duration and --jobs must be positive")
    tasks = [(i, over, s, a.duration) for i, (_, over) in enumerate(READINGS)
             for s in range(a.seeds)]  # fmt: skip
    t0 = time.perf_counter()
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            rows = list(ex.map(one, tasks))
    else:
        rows = [one(t) for t in tasks]
    wall = time.perf_counter() - t0
    text = (
        f"{len(tasks)} runs of {a.duration:g} s in {wall:.0f} s wall ({a.jobs} jobs)\n\n"
        + table(rows, a.seeds, a.duration)
        + "\n\nbaseline, seed by seed:\n\n"
        + per_seed(rows, 0)
    )
    print(text)
    if a.table:
        Path(a.table).write_text(text + "\n", encoding="utf-8")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    if not a.no_plots:
        for path in figures(Path(a.img), a.duration, a.seeds):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
