"""The commands figure: collective thrust with hover thrust and its clamp, body rates with theirs.

Thrust is normalized 0..1 (what SET_ATTITUDE_TARGET carries); rates are body FRD rad/s. Dashed
lines are the saturation limits the commands are clamped to before sending.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from offboard.plots import figure
from offboard.plots.trace import FlightTrace, break_at_gaps

RATE_NAMES = ("roll rate p", "pitch rate q", "yaw rate r")
RATE_COLORS = ("tab:blue", "tab:orange", "tab:green")


def commands_figure(trace: FlightTrace) -> Any:
    """A Figure with axes [thrust, body rates] sharing the time axis."""
    fig = figure(figsize=(13, 7), layout="constrained")
    thrust_ax, rate_ax = fig.subplots(2, 1, sharex=True)
    t = np.asarray(trace.cmd_t_s, dtype=float)
    cmds = np.column_stack([trace.thrust, trace.rates_frd_rad_s]) if t.size else np.zeros((0, 4))
    if trace.break_gaps:
        t, cmds = break_at_gaps(t, cmds)
    thrust_ax.plot(t, cmds[:, 0], color="tab:purple", lw=0.9, label="thrust sent")
    lo, hi = trace.thrust_limits
    for i, v in enumerate((lo, hi)):
        thrust_ax.axhline(
            v, color="tab:red", ls="--", lw=0.9, label="saturation" if i == 0 else None
        )
    if trace.hover_thrust is not None:
        thrust_ax.axhline(
            trace.hover_thrust,
            color="k",
            ls=":",
            lw=1.0,
            label=f"hover thrust {trace.hover_thrust:.3f}",
        )
    thrust_ax.set(ylabel="collective thrust [0..1]", title="thrust", ylim=(lo - 0.05, hi + 0.05))
    thrust_ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    lim = np.asarray(trace.max_rate_rad_s, dtype=float)
    for j in range(3):
        rate_ax.plot(t, cmds[:, 1 + j], color=RATE_COLORS[j], lw=0.9, label=RATE_NAMES[j])
    for k, val in enumerate(sorted(set(float(v) for v in lim))):
        axes = ", ".join(RATE_NAMES[j][-1] for j in range(3) if float(lim[j]) == val)
        for sign in (-1, 1):
            rate_ax.axhline(
                sign * val,
                color="tab:red",
                ls=("--", "-.", ":")[k % 3],
                lw=0.8,
                label=f"saturation +-{val:g} ({axes})" if sign > 0 else None,
            )
    span = float(np.max(lim)) if lim.size else 1.0
    if cmds.size and np.isfinite(cmds[:, 1:]).any():
        span = max(span, float(np.nanmax(np.abs(cmds[:, 1:]))))
    rate_ax.set(
        ylabel="body rate FRD [rad/s]",
        title="body rates",
        xlabel=trace.time_label,
        ylim=(-1.15 * span, 1.15 * span),
    )
    rate_ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for ax in (thrust_ax, rate_ax):
        ax.grid(True, lw=0.3)
    fig.suptitle(trace.title)
    return fig
