"""``offboard bench``: wall-clock time of one full controller step (filter update + plan).

A figure, not a test: it prints the median and 99th percentile per particle count and writes
``{"controller_step_ms": {"20": {"p50": .., "p99": ..}, ...}}`` for the default controller, plus
the same per controller under ``by_controller``.
"""

from __future__ import annotations

import time

import numpy as np

from offboard.config import Config, with_overrides
from offboard.controller import make_controller
from offboard.interfaces import Observation
from offboard.metrics import percentiles_ms

PARTICLE_COUNTS = (20, 100, 1000, 4000)


def time_controller_step(
    cfg: Config, particles: int, repetitions: int, warmup: int = 10, seed: int = 0
) -> dict[str, float | None]:
    """p50/p99 in ms of OffboardController.update on a hovering vehicle's noisy samples (wall
    clock), and cpu_p50: the median of the same steps' thread CPU time, which leaves out the
    time the thread waited for a core (on a shared machine the wall figure includes it)."""
    cfg = with_overrides(cfg, **{"filter.particles": particles})
    ctrl = make_controller(cfg, np.array([20.0, 0.0, -5.0]), seed)
    rng = np.random.default_rng(seed + 1)
    samples = []
    cpu = []
    for k in range(warmup + repetitions):
        obs = Observation(
            t_s=k * cfg.dt_s,
            pos_ned_m=rng.normal(0.0, 0.03, 3),
            euler_rad=rng.normal(0.0, 0.01, 3),
            rates_frd_rad_s=rng.normal(0.0, 0.01, 3),
        )
        c0 = time.thread_time()
        t0 = time.perf_counter()
        ctrl.update(obs)
        t1 = time.perf_counter()
        c1 = time.thread_time()
        if k >= warmup:
            samples.append((t1 - t0) * 1e3)
            cpu.append((c1 - c0) * 1e3)
    fig = percentiles_ms(np.array(samples))
    fig["cpu_p50"] = percentiles_ms(np.array(cpu))["p50"]
    return fig


def repetitions(m: int, quick: bool) -> int:
    full = 300 if m <= 100 else 100 if m <= 1000 else 40
    return max(10, full // 5) if quick else full
