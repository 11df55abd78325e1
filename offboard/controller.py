"""The controller core: ``update(observation) -> command``, particle filter + a policy, no I/O.

The policy is cfg.controller: the paper's PF-MPC planner, the improved PF-MPC or the cascaded
PID baseline; all three act on the same particle filter.

Time comes only from the observations; randomness only from the Generator it is given. Fed the
same observations with the same seed it returns the same commands, which is what makes replay
of a recorded flight reproduce it exactly.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from offboard.config import Config
from offboard.control.improved_mpc import ImprovedPfMpcPlanner
from offboard.control.pf_mpc import PfMpcPlanner, Plan
from offboard.control.pid import CascadedPid
from offboard.control.reference import Reference
from offboard.estimation.disturbance import DisturbanceObserver
from offboard.estimation.particle_filter import ParticleFilter
from offboard.interfaces import Command, Observation


class OffboardController:
    """Particle filter (sec. III) + the policy cfg.controller names, on MAVLink-shaped
    observations and commands. ``planner`` is None for "pid" (its loops are ``pid``).

    Counters: ``rejected_observations`` (non-finite or not newer than the last), ``nan_commands``
    (non-finite plans replaced by hover), ``filter_resets`` (gaps longer than max_gap_s).
    """

    def __init__(self, cfg: Config, target_ned_m: np.ndarray, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.target_ned_m = _finite_vec3(target_ned_m, "target")
        self.rng = rng
        v = cfg.vehicle
        self.filter = ParticleFilter(v, cfg.filter, cfg.dt_s, rng)
        self.planner: PfMpcPlanner | ImprovedPfMpcPlanner | None = None
        self.pid: CascadedPid | None = None
        if cfg.controller == "pid":
            self.pid = CascadedPid(v, cfg.pid)
        elif cfg.controller == "improved":
            self.planner = ImprovedPfMpcPlanner(
                v, cfg.planner, cfg.improved, cfg.dt_s, cfg.filter.process_var, rng
            )
        else:
            self.planner = PfMpcPlanner(v, cfg.planner, cfg.dt_s, cfg.filter.process_var, rng)
        self.disturbance: DisturbanceObserver | None = None
        im = cfg.improved
        if cfg.controller == "improved" and im.disturbance_time_constant_s > 0:
            self.disturbance = DisturbanceObserver(
                im.disturbance_time_constant_s, im.disturbance_max_m_s2
            )
        self._hover = np.array([v.hover_thrust, 0.0, 0.0, 0.0])
        self._lo, self._hi = v.input_limits
        self.u_prev = self._hover.copy()
        self.last_plan: Plan | None = None
        self.last_command: Command | None = None
        self.steps = 0
        self.rejected_observations = 0
        self.nan_commands = 0
        self.filter_resets = 0

    def hover_command(self, t_s: float) -> Command:
        return Command(t_s, float(self._hover[0]), np.zeros(3))

    def update(self, obs: Observation) -> Command:
        obs = _sanitized(obs)
        if not _valid(obs) or (self.filter.t_s is not None and obs.t_s <= self.filter.t_s):
            self.rejected_observations += 1
            return (
                self.last_command
                if self.last_command is not None
                else self.hover_command(obs.t_s if math.isfinite(obs.t_s) else 0.0)
            )
        pf = self.filter
        dist = self.disturbance
        if not pf.initialized:
            pf.initialize(obs)
        elif obs.t_s - pf.t_s > self.cfg.filter.max_gap_s:
            self.filter_resets += 1
            pf.initialize(obs)
            if dist is not None:
                dist.reset()
        else:
            pf.predict(self.u_prev, obs.t_s - pf.t_s, None if dist is None else dist.accel_ned_m_s2)
            v_prior = None if dist is None else pf.estimate()[3:6]
            reinits = pf.reinit_count
            pf.update(obs)
            if dist is not None and pf.reinit_count == reinits:
                dist.update(v_prior, pf.estimate()[3:6])
        plan = None
        if self.pid is not None:
            u = self.pid.command(pf.estimate(), self.target_ned_m, obs.t_s)
        else:
            assert self.planner is not None
            ref = Reference.for_planner(obs.pos_ned_m, self.target_ned_m, self.cfg.planner)
            if isinstance(self.planner, ImprovedPfMpcPlanner):
                push = None if dist is None else dist.accel_ned_m_s2
                plan = self.planner.plan(pf.particles, pf.logw, self.u_prev, ref, obs.t_s, push)
            else:
                plan = self.planner.plan(pf.particles, pf.logw, self.u_prev, ref, obs.t_s)
            u = plan.u
        if not np.all(np.isfinite(u)):
            self.nan_commands += 1
            u = self._hover.copy()
        u = np.minimum(np.maximum(u, self._lo), self._hi)
        self.u_prev = u
        self.last_plan = plan
        self.steps += 1
        cmd = Command(obs.t_s, float(u[0]), u[1:].copy())
        self.last_command = cmd
        return cmd

    def estimate(self) -> np.ndarray:
        """Weighted mean state (12,) of the filter."""
        return self.filter.estimate()


def make_controller(cfg: Config, target_ned_m: np.ndarray, seed: int) -> OffboardController:
    """The controller the CLI flies, with its own Generator seeded by ``seed``."""
    target = np.asarray(target_ned_m, dtype=float)
    return OffboardController(cfg, target, np.random.default_rng(seed))


def _finite_vec3(v: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be three finite numbers (N, E, D metres), got {v!r}")
    return a


def _valid(obs: Observation) -> bool:
    return math.isfinite(obs.t_s) and bool(np.all(np.isfinite(obs.pos_ned_m)))


def _sanitized(obs: Observation) -> Observation:
    """Drop optional measurements that are not finite (the position alone still serves)."""
    bad = [
        name
        for name in ("euler_rad", "rates_frd_rad_s", "vel_ned_m_s")
        if getattr(obs, name) is not None and not np.all(np.isfinite(getattr(obs, name)))
    ]
    return dataclasses.replace(obs, **dict.fromkeys(bad)) if bad else obs
