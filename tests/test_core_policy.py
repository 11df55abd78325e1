"""The Policy protocol and its registry, the eq. 29 accumulator, and the Controller protocol."""

from __future__ import annotations

import inspect
import subprocess
import sys

import numpy as np
import pytest

from offboard.config import CONTROLLERS, Config, ConfigError, with_overrides
from offboard.control.cost import PathCost
from offboard.control.plan import PlanView, RolloutPlan
from offboard.control.policy import POLICIES, Belief, Decision, Policy, make_policy
from offboard.control.reference import Reference
from offboard.controller import make_controller
from offboard.interfaces import Command, CommandSource, Controller, Observation
from offboard.model import dynamics

CFG = Config()
TARGET = np.array([20.0, 0.0, -5.0])


def _belief(m: int = 20) -> Belief:
    rng = np.random.default_rng(1)
    x = np.repeat(dynamics.hover_state(np.array([0.0, 0.0, -1.0])), m, axis=0)
    x[:, :3] += rng.normal(0.0, 0.05, (m, 3))
    logw = np.full(m, -np.log(m))
    hover = np.array([CFG.vehicle.hover_thrust, 0.0, 0.0, 0.0])
    return Belief(x, logw, x.mean(axis=0), hover, np.zeros(3))


def test_the_registry_names_every_configurable_controller() -> None:
    assert tuple(POLICIES) == CONTROLLERS


@pytest.mark.parametrize("name", CONTROLLERS)
def test_every_registered_policy_acts_with_the_same_call(name: str) -> None:
    cfg = with_overrides(CFG, controller=name)
    policy = make_policy(name, cfg, np.random.default_rng(0))
    assert isinstance(policy, Policy)
    params = list(inspect.signature(type(policy).act).parameters)
    assert params == ["self", "belief", "reference", "t_s"]
    belief = _belief()
    ref = Reference.for_planner(np.array([0.0, 0.0, -1.0]), TARGET, cfg.planner)
    decision = policy.act(belief, ref, 0.5)
    assert isinstance(decision, Decision)
    assert decision.u.shape == (4,) and np.all(np.isfinite(decision.u))
    lo, hi = cfg.vehicle.input_limits
    assert np.all(decision.u >= lo) and np.all(decision.u <= hi)
    if name == "pid":
        assert decision.plan is None
    else:
        plan = decision.plan
        assert isinstance(plan, PlanView)
        np.testing.assert_array_equal(plan.u, decision.u)
        m, n = belief.particles.shape[0], cfg.planner.horizon
        assert plan.trajectories().shape == (m, n + 1, 3)
        assert plan.input_sequences().shape == (n, m, 4)


def test_the_registry_rejects_an_unknown_name_naming_the_known_ones() -> None:
    with pytest.raises(ConfigError, match=r"one of paper, improved, pid, got 'magic'"):
        make_policy("magic", CFG, np.random.default_rng(0))


def test_the_pid_does_not_import_the_pf_mpc_planners() -> None:
    code = (
        "import sys, numpy as np\n"
        "from offboard.config import Config, with_overrides\n"
        "from offboard.controller import make_controller\n"
        "make_controller(with_overrides(Config(), controller='pid'), np.zeros(3), 0)\n"
        "mods = ('offboard.control.pf_mpc', 'offboard.control.improved_mpc')\n"
        "assert not any(m in sys.modules for m in mods), [m for m in mods if m in sys.modules]\n"
        "make_controller(with_overrides(Config(), controller='paper'), np.zeros(3), 0)\n"
        "assert 'offboard.control.pf_mpc' in sys.modules\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def _rows(*positions: tuple[float, float, float]) -> np.ndarray:
    """Positions of the particles at one step as rows (3, M)."""
    return np.array(positions, dtype=float).T


def test_eq29_on_two_particles_over_two_steps_by_hand() -> None:
    # Target straight above the start: d of eq. 28 is the distance to the target (0, 0, -2).
    ref = Reference.build(np.zeros(3), np.array([0.0, 0.0, -2.0]), 3.0)
    lam = 0.25
    cost = PathCost(ref, lam, _rows((0.0, 0.0, 0.0), (3.0, 0.0, -2.0)))  # d_0 = 2, 3
    np.testing.assert_array_equal(cost.add_step(_rows((0.0, 0.0, -1.0), (0.0, 4.0, -2.0))), [1, 4])
    np.testing.assert_array_equal(cost.add_step(_rows((0.0, 0.0, -2.0), (0.0, 0.0, 1.0))), [0, 3])
    total = cost.finish(_rows((0.0, 0.0, -2.0), (0.0, 0.0, 1.0)))
    # J = lam (d_0 + d_1 + d_2) + (1 - lam) |r - x_2|
    np.testing.assert_allclose(total, [0.25 * 3 + 0.75 * 0, 0.25 * 10 + 0.75 * 3], rtol=1e-15)
    with pytest.raises(RuntimeError):
        cost.finish(_rows((0.0, 0.0, -2.0), (0.0, 0.0, 1.0)))


def test_eq29_follows_a_resampling() -> None:
    ref = Reference.build(np.zeros(3), np.array([0.0, 0.0, -2.0]), 3.0)
    cost = PathCost(ref, 0.25, _rows((0.0, 0.0, 0.0), (3.0, 0.0, -2.0)))
    cost.add_step(_rows((0.0, 0.0, -1.0), (0.0, 4.0, -2.0)))  # 0.75, 1.75 so far
    cost.select(np.array([1, 0]))  # the paths swap slots
    cost.add_step(_rows((0.0, 0.0, -2.0), (0.0, 0.0, 1.0)))  # + 0, + 0.75
    total = cost.finish(_rows((0.0, 0.0, -2.0), (0.0, 0.0, 1.0)))  # + 0, + 2.25
    np.testing.assert_allclose(total, [1.75, 3.75], rtol=1e-15)


def test_the_improved_plan_costs_its_rollouts_by_eq29() -> None:
    cfg = with_overrides(CFG, controller="improved")
    policy = make_policy("improved", cfg, np.random.default_rng(0))
    ref = Reference.for_planner(np.array([0.0, 0.0, -1.0]), TARGET, cfg.planner)
    plan = policy.act(_belief(), ref, 0.0).plan
    assert isinstance(plan, RolloutPlan)
    traj = plan.trajectories()  # (M, N_P + 1, 3)
    cost = PathCost(ref, cfg.planner.lam, traj[:, 0].T)
    for j in range(1, traj.shape[1]):
        cost.add_step(traj[:, j].T)
    np.testing.assert_allclose(cost.finish(traj[:, -1].T), plan.cost, rtol=1e-12)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_the_offboard_controller_is_a_controller(name: str) -> None:
    ctrl: Controller = make_controller(with_overrides(CFG, controller=name), TARGET, 0)
    assert isinstance(ctrl, Controller)
    for k in range(3):
        ctrl.update(Observation(k * CFG.dt_s, np.array([0.0, 0.0, -1.0]), np.zeros(3)))
    assert ctrl.steps == 3 and ctrl.rejected_observations == 0
    assert ctrl.nan_commands == 0 and ctrl.filter_resets == 0 and ctrl.filter_resamples >= 0
    assert ctrl.estimate().shape == (12,) and 0.0 < ctrl.ess <= CFG.filter.particles
    assert ctrl.disturbance_estimate.shape == (3,)
    assert (ctrl.last_plan is None) == (name == "pid")


class _Hover:
    """The least a live loop can fly: a command source without a filter."""

    def update(self, obs: Observation) -> Command:
        return self.hover_command(obs.t_s)

    def hover_command(self, t_s: float) -> Command:
        return Command(t_s, 0.5, np.zeros(3))


def test_a_command_source_needs_only_update_and_hover() -> None:
    source: CommandSource = _Hover()
    assert isinstance(source, CommandSource) and not isinstance(source, Controller)
    ctrl: CommandSource = make_controller(CFG, TARGET, 0)
    assert isinstance(ctrl, CommandSource)
