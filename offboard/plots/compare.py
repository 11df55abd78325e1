"""The comparison figures: per scenario, the paths of every controller, and a box plot per figure.

Paths are the true paths of the first seed (local NED m): top view (east right, north up) and
side view (horizontal distance from the start right, altitude -D up), both at equal aspect,
with the reference curve of eq. 27 and the target's reach radius. The box plots show, for each
figure of ``offboard.compare.FIGURES``, its spread over the seeds per controller.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from offboard.config import REACH_RADIUS_M
from offboard.plots import figure
from offboard.plots.flight import draw_target

UNITS = {  # figure name -> axis label
    "time_to_target_s": "time to target [s] (not reached: the duration)",
    "rms_path_error_m": "RMS distance to the reference [m]",
    "final_distance_m": "final distance [m]",
    "max_thrust": "max thrust [0..1]",
    "saturated_fraction": "saturated commands [fraction]",
    "input_total_variation": "input total variation [1/s]",
    "controller_step_ms": "controller step [ms]",
}


def paths_figure(
    name: str,
    start_ned_m: Sequence[float],
    target_ned_m: Sequence[float],
    reference_ned_m: np.ndarray,
    paths: Mapping[str, Any],
    seed: int,
) -> Any:
    """A Figure with axes [top view, side view]: every controller's path (T, 3) NED m."""
    fig = figure(figsize=(13, 5.5), layout="constrained")
    top, side = fig.subplots(1, 2)
    s0 = np.asarray(start_ned_m, dtype=float)
    tgt = np.asarray(target_ned_m, dtype=float)

    def along(p: np.ndarray) -> np.ndarray:
        return np.hypot(p[:, 0] - s0[0], p[:, 1] - s0[1])

    ref = np.asarray(reference_ned_m, dtype=float)
    top.plot(ref[:, 1], ref[:, 0], "k:", lw=1, label="reference (eq. 27)")
    side.plot(along(ref), -ref[:, 2], "k:", lw=1, label="reference (eq. 27)")
    for c, path in paths.items():
        p = np.asarray(path, dtype=float)
        top.plot(p[:, 1], p[:, 0], lw=1.2, label=c)
        side.plot(along(p), -p[:, 2], lw=1.2, label=c)
    top.plot(s0[1], s0[0], "o", color="tab:green", ms=6, label="start")
    side.plot(0.0, -s0[2], "o", color="tab:green", ms=6)
    draw_target(top, tgt[1], tgt[0], REACH_RADIUS_M, label=True)
    draw_target(side, math.hypot(tgt[0] - s0[0], tgt[1] - s0[1]), -tgt[2], REACH_RADIUS_M, False)
    top.set(xlabel="east [m]", ylabel="north [m]", title=f"{name}: top view")
    side.set(
        xlabel="horizontal distance from start [m]",
        ylabel="altitude -D [m]",
        title=f"{name}: side view",
    )
    for ax in (top, side):
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
    top.legend(fontsize=8, loc="best")
    fig.suptitle(f"scenario {name}: true paths, seed {seed}")
    return fig


def boxes_figure(
    name: str, per_seed: Mapping[str, Sequence[Mapping[str, Any]]], figures: Sequence[str]
) -> Any:
    """A Figure with one box plot per figure name: its values over the seeds, per controller.

    per_seed maps controller -> rows (one per seed) holding the figures."""
    n = len(figures)
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig = figure(figsize=(3.6 * cols, 3.4 * rows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    controllers = list(per_seed)
    labels = [
        f"{c}\n{sum(bool(r.get('reached')) for r in per_seed[c])}/{len(per_seed[c])} reached"
        for c in controllers
    ]
    for ax, fname in zip(axes, figures, strict=False):
        data = [
            [float(r[fname]) for r in per_seed[c] if r.get(fname) is not None] for c in controllers
        ]
        ax.boxplot(data, tick_labels=labels)
        for i, vals in enumerate(data):
            ax.plot(np.full(len(vals), i + 1.0), vals, ".", color="tab:blue", ms=4, alpha=0.6)
        ax.set_title(fname, fontsize=9)
        ax.set_ylabel(UNITS.get(fname, fname), fontsize=8)
        ax.grid(True, axis="y", lw=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    seeds = max((len(v) for v in per_seed.values()), default=0)
    fig.suptitle(f"scenario {name}: {seeds} seeds per controller")
    return fig
