"""The paper's own setting: the literal PF-MPC (u = [a; alpha]) against a point-mass truth.

The truth is a point mass in the paper's frame (x forward, y, z up) driven by the chosen
acceleration plus the paper's process noise Sigma_v (on [a; alpha], per step); the controller
sees its position plus Sigma_w, one sample per Delta. It starts at rest at the start. The
figures the paper's Fig. 4 invites are measured: closest approach and when, whether it came
within ``CLOSE_M``, the distance at k = 200 (the last step Fig. 4 shows) and at the end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offboard.control.paper_literal import LiteralPlan, PaperLiteralConfig, PaperLiteralController
from offboard.model.paper_linear import point_mass_step

CLOSE_M = 0.25  # "passes close to the target": within this distance at some step
FIG4_LAST_STEP = 200  # Fig. 4 shows k = 10, 100, 200
PAPER_TARGET_M = (20.0, 0.0, 5.0)  # r of sec. IV-A2, paper frame (z up)


def ned_to_paper(v: Any) -> np.ndarray:
    """Local NED (N, E, D) -> the paper's frame (x = N, y = -E, z = -D)."""
    a = np.asarray(v, dtype=float)
    return a * np.array([1.0, -1.0, -1.0])


paper_to_ned = ned_to_paper  # the map is its own inverse


@dataclass
class LiteralResult:
    """T steps of dt_s: t_s (T,), true_m, meas_m, est_m (T, 3) and inputs (T, 6) (paper frame:
    x forward, z up, m and m/s^2, rad/s^2); distance_m (T,) true distance to the target;
    plans[k]: the LiteralPlan of the steps asked for; summary: the measured figures."""

    summary: dict[str, Any]
    t_s: np.ndarray
    true_m: np.ndarray
    meas_m: np.ndarray
    est_m: np.ndarray
    inputs: np.ndarray
    distance_m: np.ndarray
    target_m: np.ndarray
    plans: dict[int, LiteralPlan] = field(default_factory=dict)


def simulate_paper_linear(
    cfg: PaperLiteralConfig,
    target_m: Any = PAPER_TARGET_M,
    seed: int = 0,
    duration_s: float = 5.0,
    start_m: Any = (0.0, 0.0, 0.0),
    keep_plans: tuple[int, ...] = (),
) -> LiteralResult:
    """Fly the literal PF-MPC for duration_s from rest at start_m (paper frame) to target_m."""
    truth_seq, ctrl_seq = np.random.SeedSequence(seed).spawn(2)
    truth_rng = np.random.default_rng(truth_seq)
    target = np.asarray(target_m, dtype=float)
    ctrl = PaperLiteralController(cfg, target, np.random.default_rng(ctrl_seq))
    dt = cfg.dt_s
    steps = round(duration_s / dt)
    xi_std = np.sqrt(np.asarray(cfg.process_var, dtype=float)[:3])
    eta_std = np.sqrt(np.asarray(cfg.measurement_var, dtype=float)[:3])
    pos = np.asarray(start_m, dtype=float).copy()
    vel = np.zeros(3)
    t_s = np.arange(steps) * dt
    true, meas, est = np.empty((steps, 3)), np.empty((steps, 3)), np.empty((steps, 3))
    inputs = np.empty((steps, 6))
    plans: dict[int, LiteralPlan] = {}
    step_ms: list[float] = []
    for k in range(steps):
        y = pos + truth_rng.standard_normal(3) * eta_std
        t0 = time.perf_counter()
        u = ctrl.update(y)
        step_ms.append((time.perf_counter() - t0) * 1e3)
        if k in keep_plans and ctrl.last_plan is not None:
            plans[k] = ctrl.last_plan
        true[k], meas[k], est[k], inputs[k] = pos, y, ctrl.estimate()[:3], u
        a = u[:3] + truth_rng.standard_normal(3) * xi_std
        pos, vel = point_mass_step(pos, vel, a, dt)
    dist = np.linalg.norm(true - target, axis=1)
    summary = literal_summary(t_s, dist, cfg, seed, target, step_ms)
    summary["filter_resamples"] = ctrl.filter_resamples
    summary["horizon_resamples"] = ctrl.horizon_resamples
    return LiteralResult(summary, t_s, true, meas, est, inputs, dist, target, plans)


def literal_summary(
    t_s: np.ndarray,
    distance_m: np.ndarray,
    cfg: PaperLiteralConfig,
    seed: int,
    target_m: np.ndarray,
    step_ms: list[float],
) -> dict[str, Any]:
    """The measured figures of one run (distances m, times s since the start)."""
    finite = np.isfinite(distance_m)
    i = int(np.argmin(np.where(finite, distance_m, np.inf))) if finite.any() else 0
    k200 = min(FIG4_LAST_STEP, len(distance_m) - 1)
    ms = np.asarray(step_ms, dtype=float)
    return {
        "model": "paper-linear",
        "controller": "paper",
        "seed": seed,
        "target_paper_m": [float(x) for x in target_m],
        "target_ned_m": [float(x) for x in paper_to_ned(target_m)],
        "duration_s": float(len(t_s) * cfg.dt_s),
        "closest_m": float(distance_m[i]),
        "closest_t_s": float(t_s[i]),
        f"within_{CLOSE_M:g}_m": bool(distance_m[i] < CLOSE_M),
        "distance_at_k200_m": float(distance_m[k200]),
        "final_distance_m": float(distance_m[-1]),
        "particles": cfg.particles,
        "horizon": cfg.horizon,
        "controller_step_ms": {
            "p50": float(np.percentile(ms, 50)) if ms.size else 0.0,
            "p99": float(np.percentile(ms, 99)) if ms.size else 0.0,
        },
        "config": {k: v for k, v in cfg.__dict__.items()},
    }


LITERAL_CSV_COLUMNS = (
    "t_s",
    "true_x_m", "true_y_m", "true_z_m",
    "meas_x_m", "meas_y_m", "meas_z_m",
    "est_x_m", "est_y_m", "est_z_m",
    "a_x_m_s2", "a_y_m_s2", "a_z_m_s2",
    "alpha_x_rad_s2", "alpha_y_rad_s2", "alpha_z_rad_s2",
    "distance_m",
)  # fmt: skip


def write_literal_csv(result: LiteralResult, path: Any) -> None:
    """The time series of a literal run as CSV (paper frame: x forward, z up)."""
    import csv

    cols = np.column_stack(
        [result.t_s, result.true_m, result.meas_m, result.est_m, result.inputs, result.distance_m]
    )
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(LITERAL_CSV_COLUMNS)
        for row in cols:
            w.writerow([f"{v:.6g}" for v in row])
