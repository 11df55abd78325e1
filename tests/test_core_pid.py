"""The cascaded PID baseline: signs, equilibrium, limits, and the closed loop with seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.config import Config, ConfigError, PidParams, config_from_dict, with_overrides
from offboard.control.pid import CascadedPid
from offboard.model import dynamics
from offboard.model.params import VehicleParams
from offboard.sim.world import World
from offboard.simulate import simulate

V = VehicleParams()


def _cmd(target: tuple[float, float, float], state: np.ndarray | None = None,
         params: PidParams | None = None) -> np.ndarray:  # fmt: skip
    pid = CascadedPid(V, params or PidParams())
    x = dynamics.hover_state()[0] if state is None else state
    return pid.command(x, np.asarray(target, dtype=float), 0.0)


def test_hovering_at_the_target_commands_hover_thrust_and_no_rates() -> None:
    u = _cmd((0.0, 0.0, 0.0))
    assert u[0] == pytest.approx(V.hover_thrust, abs=1e-12)
    np.testing.assert_allclose(u[1:], 0.0, atol=1e-12)


@pytest.mark.parametrize(
    ("target", "index", "sign"),
    [
        ((5.0, 0.0, 0.0), 2, -1.0),  # north: pitch nose down (q < 0 in FRD)
        ((-5.0, 0.0, 0.0), 2, 1.0),
        ((0.0, 5.0, 0.0), 1, 1.0),  # east: roll right (p > 0)
        ((0.0, -5.0, 0.0), 1, -1.0),
    ],
)
def test_horizontal_error_tilts_towards_the_target(target, index, sign) -> None:
    u = _cmd(target)
    assert sign * u[index] > 0.0
    assert u[0] >= V.hover_thrust - 1e-12  # tilting keeps the vertical thrust


def test_target_above_adds_thrust_and_below_removes_it() -> None:
    assert _cmd((0.0, 0.0, -3.0))[0] > V.hover_thrust + 0.05
    assert _cmd((0.0, 0.0, 3.0))[0] < V.hover_thrust - 0.05


def test_commands_stay_in_the_box_and_the_tilt_limit_holds() -> None:
    p = PidParams(tilt_max_rad=0.3)
    pid = CascadedPid(V, p)
    rng = np.random.default_rng(4)
    lo, hi = V.input_limits
    for _ in range(200):
        x = dynamics.hover_state(rng.normal(0.0, 20.0, 3))[0]
        x[dynamics.VEL] = rng.normal(0.0, 5.0, 3)
        x[dynamics.ATT] = rng.normal(0.0, 0.5, 3)
        u = pid.command(x, rng.normal(0.0, 50.0, 3), 0.0)
        assert np.all(u >= lo) and np.all(u <= hi)
        f, _ = pid._thrust_vector(rng.normal(0.0, 30.0, 3))
        assert math.atan2(math.hypot(f[0], f[1]), -f[2]) <= 0.3 + 1e-9
        assert np.linalg.norm(f) <= p.thrust_max + 1e-9


def test_attitude_error_is_corrected_in_the_right_direction() -> None:
    x = dynamics.hover_state()[0]
    x[dynamics.ATT] = (0.2, -0.1, 0.3)  # rolled right, nose up... pitched down, yawed right
    u = _cmd((0.0, 0.0, 0.0), x)
    assert u[1] < 0.0 and u[2] > 0.0 and u[3] < 0.0


def test_pid_reaches_the_paper_target() -> None:
    cfg = with_overrides(Config(), controller="pid")
    for seed in (0, 1):
        s = simulate(cfg, (20.0, 0.0, -5.0), seed=seed, duration_s=20.0).summary
        assert s["reached"], s
        assert s["nan_commands"] == 0 and 0.0 <= s["min_thrust"] <= s["max_thrust"] <= 1.0


def test_integrator_removes_the_offset_of_a_heavier_vehicle() -> None:
    """20 % more mass than the model: P alone sags; the velocity integrator lifts the estimate
    back to the target. The truth stays lower by the filter's own bias: its model expects the
    extra thrust to climb, so its position estimate sits above the vehicle."""
    cfg = with_overrides(Config(), controller="pid")
    heavy = World(mass_factor=1.2)
    r = simulate(cfg, (0.0, 0.0, -2.0), seed=2, duration_s=25.0, world=heavy)
    p_only = simulate(with_overrides(cfg, **{"pid.vel_i": (0.0, 0.0)}), (0.0, 0.0, -2.0), seed=2,
                      duration_s=25.0, world=heavy)  # fmt: skip
    est_offset = abs(np.mean(r.est_ned_m[-500:, 2]) + 2.0)
    true_offset = abs(np.mean(r.true_ned_m[-500:, 2]) + 2.0)
    sag = abs(np.mean(p_only.true_ned_m[-500:, 2]) + 2.0)
    assert est_offset < 0.1
    assert true_offset < 0.35 and true_offset < sag - 0.2
    # It holds the extra weight with extra thrust: hover thrust times the mass factor.
    assert np.mean(r.commands[-500:, 0]) == pytest.approx(1.2 * V.hover_thrust, rel=0.05)


def test_pid_config_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"pid\.tilt_max_rad"):
        config_from_dict({"pid": {"tilt_max_rad": 2.0}})
    with pytest.raises(ConfigError, match=r"pid\.nope"):
        config_from_dict({"pid": {"nope": 1}})
    with pytest.raises(ConfigError, match="thrust_min"):
        config_from_dict({"pid": {"thrust_min": 0.9, "thrust_max": 0.5}})
