"""Headless closed loop: the controller core against the paper's model used as truth.

The truth advances with ``offboard.model.dynamics``'s step on the configured backend (the
compiled kernel on "numba": the same flight on every CPU) and the paper's process noise Sigma_v;
the controller sees the true position (and attitude, rates) plus the measurement noise Sigma_w,
one sample per dt_s. No ground: the vehicle starts at rest, hovering, at the start position.
"""

from __future__ import annotations

import csv
import dataclasses
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offboard import resources
from offboard.config import PAPER_TARGET_NED_M, Config
from offboard.controller import make_controller
from offboard.flight.summary import controller_counters, summarize_flight
from offboard.interfaces import Observation
from offboard.model import dynamics
from offboard.model import scalar_kernel as sk
from offboard.model.kernel_support import effective_backend
from offboard.sim.disturbances import Wind
from offboard.sim.draws import TruthDraws
from offboard.sim.world import World

MODELS = ("full", "paper-linear")
"""``simulate --model``: the quadcopter model flown through thrust and body rates (``full``), or
the paper's linear model read literally, u = [a; alpha] against a point-mass truth
(``paper-linear``, with ``--controller paper``: ``offboard.sim.paper_linear``)."""
FIG4_STEPS = (10, 100, 200)  # the steps Fig. 4 of the paper shows

CSV_COLUMNS = (
    "t_s",
    "true_n_m", "true_e_m", "true_d_m",
    "est_n_m", "est_e_m", "est_d_m",
    "meas_n_m", "meas_e_m", "meas_d_m",
    "est_vel_n_m_s", "est_vel_e_m_s", "est_vel_d_m_s",
    "thrust", "p_rad_s", "q_rad_s", "r_rad_s",
    "ess",
)  # fmt: skip


@dataclass
class SimResult:
    """Time series (T rows, one per truth step of dt_s) and the summary of one headless flight.

    commands (T, 4) is the command in force at each step (thrust, p, q, r); sent (T,) marks the
    steps at which the controller ran and sent it; wind_ned_m_s (T, 3) the air velocity.
    """

    summary: dict[str, Any]
    t_s: np.ndarray
    true_ned_m: np.ndarray  # (T, 3)
    true_state: np.ndarray  # (T, 12)
    est_ned_m: np.ndarray  # (T, 3)
    meas_ned_m: np.ndarray  # (T, 3)
    est_vel_ned_m_s: np.ndarray  # (T, 3)
    commands: np.ndarray  # (T, 4) thrust, p, q, r
    ess: np.ndarray  # (T,)
    sent: np.ndarray  # (T,) bool
    wind_ned_m_s: np.ndarray  # (T, 3)
    step_ms: np.ndarray  # (number of controller runs,)
    disturbance_ned_m_s2: np.ndarray  # (T, 3) the improved controller's estimate (else 0)
    plans: dict[int, Any] = field(default_factory=dict)


def simulate(
    cfg: Config,
    target_ned_m: tuple[float, float, float] = PAPER_TARGET_NED_M,
    seed: int = 0,
    duration_s: float = 20.0,
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    keep_plans: tuple[int, ...] = (),
    world: World | None = None,
) -> SimResult:
    """Fly from rest at start_ned_m towards target_ned_m for duration_s of simulated time.

    The truth and the controller draw from independent streams spawned from ``seed``; the
    truth draws the same numbers in the same order whatever the controller does, so every
    controller meets the same noise, gusts and lost samples for a seed.
    ``keep_plans`` lists step indices whose full Plan (predicted particles) is kept.
    The time series are held in memory: a flight whose estimate
    (``offboard.resources.simulate_bytes``) exceeds the memory limit raises ResourceLimitError
    before anything is allocated.
    """
    world = world or World()
    steps = resources.simulate_steps(cfg, duration_s)
    resources.check_memory(
        resources.simulate_bytes(cfg, duration_s),
        f"a headless flight of {duration_s:g} s ({steps:.4g} steps of {cfg.dt_s:g} s, "
        f"{cfg.filter.particles} particles)",
    )
    truth_seq, ctrl_seq = np.random.SeedSequence(seed).spawn(2)
    backend = effective_backend(cfg.backend)
    truth_rng = TruthDraws(np.random.default_rng(truth_seq), backend)
    target = np.asarray(target_ned_m, dtype=float)
    ctrl = make_controller(cfg, target, int(ctrl_seq.generate_state(1)[0]))
    v_true = dataclasses.replace(cfg.vehicle, mass_kg=cfg.vehicle.mass_kg * world.mass_factor)
    drag_over_m = np.asarray(v_true.drag_n_s_m) / v_true.mass_kg
    dt = cfg.dt_s
    delay = round(world.latency_s / dt)
    air = Wind(world.wind_ned_m_s, world.gust_std_m_s, world.gust_time_constant_s, dt, truth_rng,
               exp=sk.exp)  # fmt: skip
    truth_step = dynamics.Stepper(v_true, dt, backend)
    xi_std = np.sqrt(np.asarray(cfg.noise.process_var))
    eta_std = np.sqrt(np.asarray(cfg.noise.measurement_var))
    x = dynamics.hover_state(np.asarray(start_ned_m, dtype=float))
    t_s = np.arange(steps) * dt
    true = np.empty((steps, 3))
    true_state = np.empty((steps, dynamics.NX))
    est = np.empty((steps, 3))
    meas = np.empty((steps, 3))
    est_vel = np.empty((steps, 3))
    cmds = np.empty((steps, 4))
    ess = np.empty(steps)
    sent = np.zeros(steps, dtype=bool)
    wind = np.empty((steps, 3))
    push = np.zeros((steps, 3))
    step_ms: list[float] = []
    plans: dict[int, Any] = {}
    nonfinite = 0
    in_flight: deque[tuple[int, Observation]] = deque()
    cmd = ctrl.hover_command(0.0)
    for k in range(steps):
        eta = truth_rng.standard_normal(6) * eta_std
        lost = truth_rng.random() < world.telemetry_loss
        obs = Observation(
            t_s=float(t_s[k]),
            pos_ned_m=x[0, :3] + eta[:3],
            euler_rad=x[0, 6:9] + eta[3:],
            rates_frd_rad_s=x[0, 9:12].copy(),
        )
        if not lost:
            in_flight.append((k + delay, obs))
        while in_flight and in_flight[0][0] <= k:
            t0 = time.perf_counter()
            cmd = ctrl.update(in_flight.popleft()[1])
            step_ms.append((time.perf_counter() - t0) * 1e3)
            sent[k] = True
        u = np.array([[cmd.thrust, *cmd.rates_frd_rad_s]])
        if sent[k] and not np.all(np.isfinite(u)):
            nonfinite += 1
        if k in keep_plans:
            plans[k] = ctrl.last_plan
        e = ctrl.estimate()
        true[k], meas[k], est[k], est_vel[k] = x[0, :3], obs.pos_ned_m, e[:3], e[3:6]
        true_state[k] = x[0]
        cmds[k] = u[0]
        ess[k] = ctrl.ess
        wind[k] = air.current
        push[k] = ctrl.disturbance_estimate
        xi = truth_rng.standard_normal(6) * xi_std
        xi[:3] += drag_over_m * wind[k]
        x = truth_step(np.ascontiguousarray(x.T), np.ascontiguousarray(u.T), xi[:, None]).T
        air.advance()
    all_finite = bool(np.all(np.isfinite(true)) and np.all(np.isfinite(est)))
    summary = summarize_flight(
        t_s, true, cmds[:, 0], target_ned_m, dt_s=dt, t0_s=0.0, step_ms=step_ms,
        nan_commands=nonfinite + ctrl.nan_commands, seed=seed, cfg=cfg,
        extra={
            "duration_s": steps * dt,
            "states_finite": all_finite,
            **controller_counters(ctrl),
        },
    ).to_json()  # fmt: skip
    return SimResult(
        summary, t_s, true, true_state, est, meas, est_vel, cmds, ess, sent, wind,
        np.asarray(step_ms), push, plans,
    )  # fmt: skip


def write_csv(result: SimResult, path: str | Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        cols = np.column_stack(
            [
                result.t_s,
                result.true_ned_m,
                result.est_ned_m,
                result.meas_ned_m,
                result.est_vel_ned_m_s,
                result.commands,
                result.ess,
            ]
        )
        for row in cols:
            w.writerow([f"{v:.6g}" for v in row])


def simulate_paper_linear_ned(
    literal: Any,
    target_ned_m: tuple[float, float, float] = PAPER_TARGET_NED_M,
    seed: int = 0,
    duration_s: float = 5.0,
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    keep_plans: tuple[int, ...] = (),
) -> Any:
    """``--model paper-linear``: the literal PF-MPC (``PaperLiteralConfig`` literal) from NED
    start to NED target, run in the paper's frame (x = N, z = -D);
    ``offboard.sim.paper_linear.LiteralResult``."""
    from offboard.sim.paper_linear import ned_to_paper, simulate_paper_linear

    return simulate_paper_linear(
        literal,
        ned_to_paper(target_ned_m),
        seed,
        duration_s,
        ned_to_paper(start_ned_m),
        keep_plans,
    )
