"""The controller core: ``update(observation) -> command``, particle filter + a policy, no I/O.

The policy is the one cfg.controller names in ``offboard.control.policy.POLICIES`` (the paper's
PF-MPC planner, the improved PF-MPC or the cascaded PID baseline); all act on the same particle
filter through the same call, ``policy.act(belief, reference, t_s)``.

Time comes only from the observations; randomness only from the Generator it is given. Fed the
same observations with the same seed it returns the same commands, which is what makes replay
of a recorded flight reproduce it exactly.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from offboard import scalar
from offboard.config import Config
from offboard.control.plan import PlanView
from offboard.control.policy import Belief, Policy, make_policy
from offboard.control.reference import Reference
from offboard.estimation.disturbance import DisturbanceObserver
from offboard.estimation.latency import CommandHistory, LatencyEstimator
from offboard.estimation.particle_filter import ParticleFilter, mean_state, weights_of
from offboard.interfaces import Command, Observation
from offboard.model import dynamics
from offboard.model.kernel_support import effective_backend, import_numba_array_maths
from offboard.platform_info import pin_blas_threads

RESTING_SPEED_M_S = 0.1
"""A vehicle whose reported speed (LOCAL_POSITION_NED) is below this may be resting."""
LOST_SPEED_M_S = 1.0
"""...and is taken as held (on the ground) when the filter's velocity differs from the reported
one by more than this: the model flies it off with the thrust commanded, the ground holds it."""
MOVING_SPEED_M_S = 0.3
"""A held vehicle is free again once its reported speed exceeds this."""


class OffboardController:
    """Particle filter (sec. III) + the policy cfg.controller names, on MAVLink-shaped
    observations and commands; implements ``offboard.interfaces.Controller``.

    Counters: ``rejected_observations`` (non-finite or not newer than the last, which drops a
    duplicated sample), ``nan_commands`` (non-finite inputs replaced by hover), ``filter_resets``
    (gaps longer than max_gap_s), ``steps`` (observations the policy acted on).

    Held (docs/controllers.md, "Real autopilots"): the model knows no ground. A vehicle sitting
    on it while the thrust commanded exceeds its weight's share stays put, but the filter's
    particles climb, and the position alone corrects their velocity only with a lag: on
    ArduCopter SITL the estimate read -3 m/s (climbing) for the 5 s the vehicle sat, and the
    controllers cut the thrust it needed to lift. When the reported speed is below
    RESTING_SPEED_M_S and the filter's velocity is LOST_SPEED_M_S off it, the filter restarts at
    the reported state (counted in ``held_resets``) and, until the reported speed exceeds
    MOVING_SPEED_M_S, predicts with the hover command (the commands do not move a held vehicle)
    and the policy plans from the filter's estimate without the latency ahead. A vehicle that
    reports no velocity is never held.

    Latency (cfg.latency, docs/controllers.md): a command answering the sample of time t acts on
    the vehicle from t + L. The filter applies each command L after its sample's time, and the
    policy plans from the filter's particles predicted to t + L through the commands already
    sent (the model's batched Stepper, no noise drawn). ``latency_s`` is the L modelled at the
    last step (0: none, the paper's loop exactly).
    """

    def __init__(self, cfg: Config, target_ned_m: np.ndarray, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.target_ned_m = _finite_vec3(target_ned_m, "target")
        self.rng = rng
        v = cfg.vehicle
        if effective_backend(cfg.backend) == "numba":
            import_numba_array_maths()  # before the kernels load (kernel_support says why)
        self.policy: Policy = make_policy(cfg.controller, cfg, rng)
        # The filter predicts with the policy's particle step: the compiled kernel for the
        # PF-MPC policies (compiled or loaded from cache here, before any arming), the pid's too.
        self.backend = self.policy.backend
        self.blas_threads = pin_blas_threads()  # one BLAS thread in every controller process
        self.filter = ParticleFilter(v, cfg.filter, cfg.dt_s, rng, backend=self.backend)
        self.disturbance: DisturbanceObserver | None = self.policy.disturbance_observer()
        self._hover = np.array([v.hover_thrust, 0.0, 0.0, 0.0])
        self._lo, self._hi = v.input_limits
        self.u_prev = self._hover.copy()
        lat = cfg.latency
        self.history = CommandHistory(self._hover, lat.max_s + cfg.filter.max_gap_s)
        self.latency = LatencyEstimator(lat, cfg.dt_s, v.rate_time_constant_s)
        self.latency_s = 0.0
        self._ahead = dynamics.Stepper(v, cfg.dt_s, self.backend)
        self.last_plan: PlanView | None = None
        self.last_command: Command | None = None
        self.steps = 0
        self.rejected_observations = 0
        self.nan_commands = 0
        self.filter_resets = 0
        self.held = False
        self.held_resets = 0

    def hover_command(self, t_s: float) -> Command:
        return Command(t_s, float(self._hover[0]), np.zeros(3))

    def update(self, obs: Observation) -> Command:
        obs = _sanitized(obs)
        t_last = self.filter.t_s
        if not _valid(obs) or (t_last is not None and obs.t_s <= t_last):
            self.rejected_observations += 1
            return (
                self.last_command
                if self.last_command is not None
                else self.hover_command(obs.t_s if math.isfinite(obs.t_s) else 0.0)
            )
        self.latency.observe(obs.t_s, obs.rates_frd_rad_s, self.history)
        delay = self.latency_s  # the L the commands flown so far were sent under
        belief = self._filter_step(obs, t_last, delay)
        belief = self._held_check(obs, belief)
        self.latency_s = self.latency.latency_s
        if self.latency_s > 0.0 and not self.held:
            belief = self._ahead_of(belief, obs.t_s, self.latency_s)
        reference = Reference.for_planner(obs.pos_ned_m, self.target_ned_m, self.cfg.planner)
        decision = self.policy.act(belief, reference, obs.t_s + self.latency_s)
        u = decision.u
        if not scalar.all_finite(u):
            self.nan_commands += 1
            u = self._hover.copy()
        u = np.minimum(np.maximum(u, self._lo), self._hi)
        self.u_prev = u
        self.history.add(obs.t_s, u)
        self.last_plan = decision.plan
        self.steps += 1
        cmd = Command(obs.t_s, float(u[0]), u[1:].copy())
        self.last_command = cmd
        return cmd

    def _filter_step(self, obs: Observation, t_last: float | None, delay_s: float) -> Belief:
        """Fold a valid, newer observation into the filter and the disturbance observer; the
        commands act delay_s after their sample's time (0: the last command since t_last)."""
        pf = self.filter
        dist = self.disturbance
        if t_last is None:
            pf.initialize(obs)
        elif obs.t_s - t_last > self.cfg.filter.max_gap_s:
            self.filter_resets += 1
            pf.initialize(obs)
            if dist is not None:
                dist.reset()
        else:
            push = None if dist is None else dist.accel_ned_m_s2
            elapsed = obs.t_s - t_last
            if self.held:
                segments, push = [(self._hover, elapsed)], None
            elif delay_s <= 0.0:
                segments = [(self.u_prev, elapsed)]
            else:
                segments = self.history.segments(t_last, obs.t_s, delay_s)
            v_prior, mean = pf.advance(segments, obs, push, want_prior=dist is not None)
            if dist is not None and v_prior is not None:
                dist.update(v_prior, mean[3:6])
            return Belief(pf.particles, pf.logw, mean, self.u_prev, self.disturbance_estimate)
        return Belief(pf.particles, pf.logw, pf.estimate(), self.u_prev, self.disturbance_estimate)

    def _held_check(self, obs: Observation, belief: Belief) -> Belief:
        """Enter or leave the held state from the reported velocity (class docstring); on entry
        the filter restarts at the reported state and the belief is the restarted one."""
        v = obs.vel_ned_m_s
        if v is None:
            self.held = False
            return belief
        speed = _norm3(v)
        if self.held:
            self.held = speed <= MOVING_SPEED_M_S
            return belief
        if speed >= RESTING_SPEED_M_S or _norm3(belief.mean[3:6] - v) <= LOST_SPEED_M_S:
            return belief
        self.held = True
        self.held_resets += 1
        self.filter.initialize(obs, np.asarray(v, dtype=float))
        if self.disturbance is not None:
            self.disturbance.reset()
        pf = self.filter
        return Belief(pf.particles, pf.logw, pf.estimate(), self.u_prev, self.disturbance_estimate)

    def _ahead_of(self, belief: Belief, t_s: float, latency_s: float) -> Belief:
        """The belief's particles predicted from t_s to t_s + latency_s under the commands sent
        that act then (noise-free steps of dt_s, the disturbance estimate pushing)."""
        xt = np.ascontiguousarray(belief.particles.T)
        m = xt.shape[1]
        d = belief.disturbance_ned_m_s2
        push = None
        if d.any():
            push = np.zeros((6, 1))
            push[:3, 0] = d
        dt = self.cfg.dt_s
        n = round(latency_s / dt)
        for k in range(n):
            u = self.history.at(t_s + k * dt - latency_s + 1e-9)
            ut = np.ascontiguousarray(np.broadcast_to(u[:, None], (4, m)))
            xt = self._ahead(xt, ut, push)
        particles = np.ascontiguousarray(xt.T)
        mean = mean_state(weights_of(belief.logw, self.backend), particles, self.backend)
        return Belief(particles, belief.logw, mean, belief.u_prev, belief.disturbance_ned_m_s2)

    def estimate(self) -> np.ndarray:
        """Weighted mean state (12,) of the filter."""
        return self.filter.estimate()

    @property
    def ess(self) -> float:
        """Effective sample size N_eff of the filter after the last update."""
        return self.filter.ess

    @property
    def filter_resamples(self) -> int:
        """How many times the filter resampled."""
        return self.filter.resample_count

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """The estimated unmodelled acceleration (3,) m/s^2 NED; zeros without an observer."""
        if self.disturbance is None:
            return np.zeros(3)
        return self.disturbance.accel_ned_m_s2.copy()


def make_controller(cfg: Config, target_ned_m: np.ndarray, seed: int) -> OffboardController:
    """The controller the CLI flies, with its own Generator seeded by ``seed``."""
    target = np.asarray(target_ned_m, dtype=float)
    return OffboardController(cfg, target, np.random.default_rng(seed))


def _norm3(v: np.ndarray) -> float:
    """|v| of a 3-vector in one written order (np.linalg.norm's is the BLAS's)."""
    a, b, c = np.asarray(v, dtype=float).tolist()
    return math.sqrt((a * a + b * b) + c * c)


def _finite_vec3(v: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be three finite numbers (N, E, D metres), got {v!r}")
    return a


def _valid(obs: Observation) -> bool:
    return math.isfinite(obs.t_s) and scalar.all_finite(obs.pos_ned_m)


def _sanitized(obs: Observation) -> Observation:
    """Drop optional measurements that are not finite (the position alone still serves)."""
    bad = [
        name
        for name in ("euler_rad", "rates_frd_rad_s", "vel_ned_m_s")
        if getattr(obs, name) is not None and not scalar.all_finite(getattr(obs, name))
    ]
    dropped: dict[str, Any] = dict.fromkeys(bad)
    return dataclasses.replace(obs, **dropped) if bad else obs
