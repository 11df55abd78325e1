"""The improved planner's terminal-speed cost (``improved.terminal_speed_weight``): the weights
rank eq. 29 plus weight * |v_N| of each rollout; 0 is eq. 29 alone."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offboard.config import Config, ConfigError, ImprovedParams, config_from_dict
from offboard.control.improved_mpc import ImprovedPfMpcPlanner, terminal_speed
from offboard.control.plan import RolloutPlan
from offboard.control.reference import Reference
from offboard.model import dynamics

CFG = Config()
V = CFG.vehicle


def _plan(backend: str, **improved: Any) -> RolloutPlan:
    im = dataclasses.replace(ImprovedParams(), **improved)
    planner = ImprovedPfMpcPlanner(
        V, CFG.planner, im, CFG.dt_s, CFG.filter.process_var, np.random.default_rng(3), backend
    )
    m = 24
    rng = np.random.default_rng(1)
    x = np.repeat(dynamics.hover_state(np.array([0.0, 0.0, -3.0])), m, axis=0)
    x[:, :3] += rng.normal(0.0, 0.05, (m, 3))
    x[:, 3:6] += rng.normal(0.0, 0.5, (m, 3))  # moving particles: the final speeds differ
    ref = Reference.build(np.array([0.0, 0.0, -3.0]), np.array([0.3, 0.0, -3.0]), 3.0)
    return planner.plan(x, np.zeros(m), np.array([V.hover_thrust, 0.0, 0.0, 0.0]), ref)


def test_terminal_speed_is_the_norm_of_the_final_velocity() -> None:
    x = np.zeros((3, dynamics.NX))
    x[0, 3:6] = (3.0, 4.0, 0.0)
    x[1, 3:6] = (0.0, 0.0, -2.0)
    x[2, :3] = (7.0, 7.0, 7.0)  # position does not count
    np.testing.assert_array_equal(terminal_speed(x), [5.0, 2.0, 0.0])


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_the_chosen_sequence_minimizes_eq29_plus_the_weighted_final_speed(backend: str) -> None:
    # Without averaging the sent sequence is one sampled sequence: the lowest of the score.
    weight = 5.0
    plan = _plan(backend, averaging=False, terminal_speed_weight=weight)
    score = plan.cost + weight * terminal_speed(plan.states[-1])
    best = int(np.argmin(score))
    np.testing.assert_array_equal(plan.sequence, plan.inputs[:, best, :])
    # ... which is not the lowest eq. 29 cost here (the speed changed the choice), and
    # plan.cost stays eq. 29 alone.
    plain = _plan(backend, averaging=False)
    np.testing.assert_array_equal(plan.cost, plain.cost)
    assert int(np.argmin(plan.cost)) != best
    np.testing.assert_array_equal(plain.sequence, plain.inputs[:, int(np.argmin(plain.cost)), :])


def test_weight_zero_is_eq29_alone_bit_for_bit() -> None:
    a = _plan("numpy")
    b = _plan("numpy", terminal_speed_weight=0.0)
    np.testing.assert_array_equal(a.sequence, b.sequence)
    np.testing.assert_array_equal(a.u, b.u)


def test_averaged_weights_follow_the_score() -> None:
    # With averaging, the sequence is inputs @ q with q from the score (filter weights equal).
    weight = 2.0
    plan = _plan("numpy", terminal_speed_weight=weight)
    score = plan.cost + weight * terminal_speed(plan.states[-1])
    q = np.exp(-(score - score.min()) / ImprovedParams().temperature)
    q /= q.sum()
    np.testing.assert_allclose(plan.sequence, np.einsum("nmk,m->nk", plan.inputs, q), atol=1e-12)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_weight_is_validated(bad: float) -> None:
    with pytest.raises(ConfigError, match=r"improved\.terminal_speed_weight"):
        config_from_dict({"improved": {"terminal_speed_weight": bad}})


def test_weight_loads_from_toml_and_unknown_keys_still_fail(tmp_path: Path) -> None:
    from offboard.config import load_config

    p = tmp_path / "c.toml"
    p.write_text("[improved]\nterminal_speed_weight = 0.25\n")
    assert load_config(p).improved.terminal_speed_weight == 0.25
    p.write_text("[improved]\nterminal_speed_weigth = 0.25\n")
    with pytest.raises(ConfigError, match="terminal_speed_weigth"):
        load_config(p)
