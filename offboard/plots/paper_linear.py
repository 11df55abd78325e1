"""Fig. 4 of the paper in its own setting: the literal PF-MPC on the linear model.

One row per chosen step k: (a) state values, the side view (x forward, z up, m, the paper's
frame) of the true path up to k, the particles' predicted paths over the horizon from k, the
reference curve of eq. 27 from the measurement at k and the target (the axes are not at equal
aspect: the paths run hundreds of metres forward, metres up); (b) inputs, a_x and a_z (m/s^2)
and alpha_y (rad/s^2) applied up to k and the particles' input sequences over the horizon
(after resampling inside the horizon they share their early part, so few distinct lines show).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from offboard.plots import figure

INPUTS = ((0, "a_x [m/s^2]", "tab:blue"), (2, "a_z [m/s^2]", "tab:orange"),
          (4, "alpha_y [rad/s^2]", "tab:green"))  # fmt: skip


def fig4_figure(result: Any, steps: Sequence[int], ts_m: float, title: str = "") -> Any:
    """A Figure with a row [state values, inputs] per step k of ``steps`` whose plan was kept
    (``offboard.sim.paper_linear.LiteralResult``); ts_m: T_s of eq. 27 for the curve."""
    ks = [k for k in steps if k in result.plans]
    fig = figure(figsize=(13, 3.4 * max(1, len(ks))), layout="constrained")
    axes = np.atleast_2d(fig.subplots(max(1, len(ks)), 2, squeeze=False))
    dt = float(result.t_s[1] - result.t_s[0]) if len(result.t_s) > 1 else 0.01
    r = np.asarray(result.target_m, dtype=float)
    for row, k in enumerate(ks):
        plan = result.plans[k]
        st, ax_in = axes[row]
        n = plan.states.shape[0] - 1
        for m in range(plan.states.shape[1]):
            st.plot(plan.states[:, m, 0], plan.states[:, m, 2], color="tab:gray", lw=0.6,
                    alpha=0.5, label="particles' predictions" if m == 0 else None)  # fmt: skip
        best = plan.states[:, plan.best]
        st.plot(best[:, 0], best[:, 2], color="tab:purple", lw=1.4, label="chosen line")
        st.plot(result.true_m[: k + 1, 0], result.true_m[: k + 1, 2], "k", lw=1.2,
                label="true path")  # fmt: skip
        y = result.meas_m[k]
        xs = np.linspace(y[0], max(r[0], y[0]) + 5.0, 200)
        s = (r[2] - y[2]) * (1.0 - np.exp(-(xs - y[0]) / ts_m)) + y[2]
        st.plot(xs, s, "k:", lw=1.0, label=f"reference eq. 27 (T_s {ts_m:g} m)")
        st.plot([r[0]], [r[2]], "*", color="tab:red", ms=8, label="target")
        st.set(xlabel="x forward [m]", ylabel="z up [m]",
               title=f"(a) state values, k = {k} (t = {k * dt:.2f} s), "
               f"distance {result.distance_m[k]:.2f} m")  # fmt: skip
        st.grid(True, lw=0.3)
        if row == 0:
            st.legend(fontsize=7, loc="best")
        t_hist = result.t_s[: k + 1]
        t_hor = k * dt + np.arange(n + 1) * dt
        for j, name, color in INPUTS:
            ax_in.plot(t_hor, plan.inputs[:, :, j], color=color, lw=0.5, alpha=0.35)
            ax_in.plot(t_hist, result.inputs[: k + 1, j], color=color, lw=1.3, label=name)
        ax_in.axvline(k * dt, color="k", lw=0.6, ls=":")
        ax_in.set(xlabel="time [s]", ylabel="input", title=f"(b) input, k = {k}")
        ax_in.grid(True, lw=0.3)
        if row == 0:
            ax_in.legend(fontsize=7, loc="best")
    fig.suptitle(title or "the paper's literal PF-MPC on the linear model (Fig. 4)")
    return fig


def distance_figure(runs: Sequence[Any], close_m: float, title: str = "") -> Any:
    """Distance to the target over time of several runs (one line per seed), log scale."""
    fig = figure(figsize=(11, 4.2), layout="constrained")
    ax = fig.subplots()
    for res in runs:
        ax.plot(res.t_s, res.distance_m, lw=0.9, label=f"seed {res.summary['seed']}")
    ax.axhline(close_m, color="tab:red", ls="--", lw=0.8, label=f"{close_m:g} m")
    ax.axvline(2.0, color="k", ls=":", lw=0.8, label="k = 200 (end of Fig. 4)")
    ax.set_yscale("log")
    ax.set(xlabel="time [s] (k = t / 0.01 s)", ylabel="true distance to target [m]",
           title=title or "distance to target")  # fmt: skip
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7, ncol=2, loc="best")
    return fig
