"""One call for every policy: ``act(belief, reference, t_s) -> Decision``, and the registry of
policies by the config's controller name.

A policy turns what the particle filter knows (``Belief``) into the input to apply now. The
registry imports each policy's module only when that policy is built, so a PID flight does not
load the PF-MPC planners.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from offboard.config import Config, ConfigError
from offboard.control.plan import PlanView
from offboard.control.reference import Reference
from offboard.model.kernel_support import effective_backend

if TYPE_CHECKING:
    from offboard.estimation.disturbance import DisturbanceObserver


@dataclass(frozen=True)
class Belief:
    """What the filter knows after one observation.

    particles (M, 12) and logw (M,): the filter's particles and log-weights. mean (12,): their
    weighted mean state. u_prev (4,): the input applied until now [thrust 0..1, p, q, r rad/s].
    disturbance_ned_m_s2 (3,): the estimated unmodelled acceleration, m/s^2 NED (zeros when the
    policy runs no disturbance observer). The arrays are the filter's own, not copies: read only.
    """

    particles: np.ndarray
    logw: np.ndarray
    mean: np.ndarray
    u_prev: np.ndarray
    disturbance_ned_m_s2: np.ndarray


@dataclass(frozen=True)
class Decision:
    """u (4,): the input to apply now [thrust 0..1, p, q, r rad/s]; plan: the planning step
    behind it, for inspection (None for policies that do not plan)."""

    u: np.ndarray
    plan: PlanView | None = None


@runtime_checkable
class Policy(Protocol):
    """A control policy on the particle filter's belief.

    backend: the array backend of its particle step ("numba" or "numpy"); the filter's predict
    runs on the same one, so a policy without rollouts ("numpy") never loads the kernel.
    """

    backend: str

    def act(self, belief: Belief, reference: Reference, t_s: float) -> Decision:
        """The input for the belief at vehicle time t_s (s), towards reference.target_ned_m
        along the reference of eq. 27 (policies that do not plan use the target only)."""
        ...

    def disturbance_observer(self) -> DisturbanceObserver | None:
        """A new observer whose estimate the Belief should carry for this policy, or None."""
        ...


PolicyFactory = Callable[[Config, np.random.Generator], Policy]


def _paper(cfg: Config, rng: np.random.Generator) -> Policy:
    from offboard.control.pf_mpc import PfMpcPlanner

    return PfMpcPlanner(
        cfg.vehicle,
        cfg.planner,
        cfg.dt_s,
        cfg.filter.process_var,
        rng,
        effective_backend(cfg.backend),
    )


def _improved(cfg: Config, rng: np.random.Generator) -> Policy:
    from offboard.control.improved_mpc import ImprovedPfMpcPlanner

    return ImprovedPfMpcPlanner(
        cfg.vehicle,
        cfg.planner,
        cfg.improved,
        cfg.dt_s,
        cfg.filter.process_var,
        rng,
        effective_backend(cfg.backend),
    )


def _pid(cfg: Config, rng: np.random.Generator) -> Policy:
    from offboard.control.pid import CascadedPid

    return CascadedPid(cfg.vehicle, cfg.pid, effective_backend(cfg.backend))


POLICIES: Mapping[str, PolicyFactory] = {"paper": _paper, "improved": _improved, "pid": _pid}


def make_policy(name: str, cfg: Config, rng: np.random.Generator) -> Policy:
    """The policy registered as name (cfg.controller), configured by cfg, drawing from rng."""
    try:
        factory = POLICIES[name]
    except KeyError:
        known = ", ".join(POLICIES)
        raise ConfigError(f"controller must be one of {known}, got {name!r}") from None
    return factory(cfg, rng)
