"""The flight figure: top view, side view (both at equal aspect) and distance to the target.

Top view: east to the right, north up. Side view: north to the right, altitude (-D) up. The
target is a star with the reach radius (0.5 m) drawn around it; the distance panel marks the
radius and the time the flight reached the target.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from offboard.plots import figure
from offboard.plots.trace import FlightTrace, Series, break_at_gaps

STYLE = {  # by the start of a Series label
    "true": {"color": "k", "lw": 1.2, "zorder": 3},
    "reported": {"color": "tab:gray", "lw": 0.8, "alpha": 0.8, "zorder": 2},
    "measured": {"color": "tab:gray", "lw": 0.8, "alpha": 0.8, "zorder": 2},
    "estimate": {"color": "tab:blue", "lw": 1.0, "ls": "--", "zorder": 4},
}


def _style(label: str) -> dict[str, Any]:
    for key, style in STYLE.items():
        if label.startswith(key):
            return dict(style)
    return {"lw": 1.0}


def _points(trace: FlightTrace, s: Series) -> tuple[np.ndarray, np.ndarray]:
    if trace.break_gaps:
        return break_at_gaps(s.t_s, s.ned_m)
    return s.t_s, s.ned_m


def draw_target(ax: Any, x: float, y: float, radius_m: float, label: bool) -> None:
    """A star at (x, y) and the reach circle around it (data units: needs equal aspect)."""
    from matplotlib.patches import Circle

    ax.add_patch(
        Circle(
            (x, y),
            radius_m,
            fill=False,
            color="tab:red",
            lw=1.0,
            label=f"{radius_m:g} m radius" if label else None,
        )
    )
    ax.plot([x], [y], "*", color="tab:red", ms=8, label="target" if label else None, zorder=5)


def flight_figure(trace: FlightTrace) -> Any:
    """A Figure with axes [top view, side view, distance]; PlotError without matplotlib."""
    fig = figure(figsize=(13, 9), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=(1.3, 1.0))
    top = fig.add_subplot(grid[0, 0])
    side = fig.add_subplot(grid[0, 1])
    dist = fig.add_subplot(grid[1, :])
    tgt = trace.target_ned_m
    for s in trace.paths:
        t, p = _points(trace, s)
        style = _style(s.label)
        top.plot(p[:, 1], p[:, 0], label=s.label, **style)
        side.plot(p[:, 0], -p[:, 2], label=s.label, **style)
        dist.plot(t, np.linalg.norm(p - tgt, axis=1), label=s.label, **style)
    for s in trace.paths[:1]:
        top.plot(s.ned_m[0, 1], s.ned_m[0, 0], "o", color="tab:green", ms=6, label="start")
        side.plot(s.ned_m[0, 0], -s.ned_m[0, 2], "o", color="tab:green", ms=6)
    draw_target(top, tgt[1], tgt[0], trace.reach_radius_m, label=True)
    draw_target(side, tgt[0], -tgt[2], trace.reach_radius_m, label=False)
    top.set(xlabel="east [m]", ylabel="north [m]", title="top view")
    side.set(xlabel="north [m]", ylabel="altitude -D [m]", title="side view")
    for ax in (top, side):
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
    top.legend(fontsize=8, loc="best")
    dist.axhline(
        trace.reach_radius_m, color="tab:red", ls=":", lw=1.0, label=f"{trace.reach_radius_m:g} m"
    )
    if trace.reached_s is not None:
        dist.axvline(
            trace.reached_s,
            color="tab:green",
            ls="--",
            lw=1.0,
            label=f"reached at {trace.reached_s:.2f} s",
        )
    dist.set_yscale("log")
    dist.set(
        xlabel=trace.time_label,
        ylabel="distance to target [m]",
        title="distance to target" + ("" if trace.reached_s is not None else " (not reached)"),
    )
    dist.grid(True, which="major", lw=0.4)
    dist.grid(True, which="minor", lw=0.15)
    dist.legend(fontsize=8, loc="best")
    fig.suptitle(trace.title)
    return fig
