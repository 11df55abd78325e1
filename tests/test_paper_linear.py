"""simulate --model paper-linear: the paper's literal PF-MPC on the linear model of eqs. 12-14."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from offboard.cli import main
from offboard.config import ConfigError
from offboard.control.paper_literal import (
    PaperLiteralConfig,
    PaperLiteralController,
    literal_config_from_dict,
    load_literal_config,
)
from offboard.model.paper_linear import LinearModel, point_mass_step, transition
from offboard.sim.paper_linear import ned_to_paper, simulate_paper_linear


def test_linear_model_is_the_exact_double_integrator():
    dt = 0.01
    phi, gamma = transition(dt)
    assert phi.shape == (12, 12) and gamma.shape == (12, 6)
    x = np.arange(12.0)[None, :] * 0.1
    u = np.array([[1.0, -2.0, 3.0, 0.5, -0.5, 0.25]])
    nxt = LinearModel(dt).step(x, u)[0]
    pos, vel = point_mass_step(x[0, :3], x[0, 3:6], u[0, :3], dt)
    np.testing.assert_allclose(nxt[:3], pos, rtol=0, atol=1e-15)
    np.testing.assert_allclose(nxt[3:6], vel, rtol=0, atol=1e-15)
    ang, rate = point_mass_step(x[0, 6:9], x[0, 9:12], u[0, 3:6], dt)
    np.testing.assert_allclose(nxt[6:9], ang, atol=1e-15)
    np.testing.assert_allclose(nxt[9:12], rate, atol=1e-15)


def test_sigma_u_readings_give_the_step_std():
    base = dict(input_var=(10.5, 0, 10.5, 0, 6, 0), dt_s=0.01)
    std = {u: PaperLiteralConfig(input_var_unit=u, **base).input_std_per_step()[0]  # type: ignore[arg-type]
           for u in ("step", "second", "std")}  # fmt: skip
    assert std["step"] == math.sqrt(10.5)
    assert std["second"] == math.sqrt(10.5 * 0.01)
    assert std["std"] == 10.5


def test_config_from_toml_names_unknown_keys_and_bad_values(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[paper_literal]\nterminal = "state"\nreference_ts_m = 10.0\n')
    c = load_literal_config(p)
    assert c.terminal == "state" and c.reference_ts_m == 10.0
    with pytest.raises(ConfigError, match="unknown key 'horizn'"):
        literal_config_from_dict({"horizn": 4})
    with pytest.raises(ConfigError, match="terminal must be one of"):
        literal_config_from_dict({"terminal": "velocity"})
    with pytest.raises(ConfigError, match="particles: expected int"):
        literal_config_from_dict({"particles": 2.5})
    with pytest.raises(ConfigError, match="input_var must be 6"):
        literal_config_from_dict({"input_var": [1, 2, 3]})


def _controller(**over) -> PaperLiteralController:
    cfg = PaperLiteralConfig(**over)
    return PaperLiteralController(cfg, np.array([20.0, 0.0, 5.0]), np.random.default_rng(3))


@pytest.mark.parametrize(("threshold", "expect"), [(0.0, "none"), (1.0, "every")])
def test_horizon_resampling_threshold(threshold, expect):
    ctrl = _controller(horizon_resample_threshold=threshold)
    ctrl.update(np.zeros(3))
    plan = ctrl.last_plan
    assert plan is not None
    assert plan.resamples == (0 if expect == "none" else ctrl.cfg.horizon)


def test_the_input_sent_is_the_first_of_the_cheapest_line_and_y_stays_zero():
    ctrl = _controller()
    for k in range(5):
        u = ctrl.update(np.array([0.01 * k, 0.0, 0.0]))
        plan = ctrl.last_plan
        assert plan is not None
        assert plan.cost[plan.best] == plan.cost.min()
        np.testing.assert_array_equal(u, plan.inputs[0, plan.best])
        # the paper's zeros on y: no input, no motion along y
        assert u[1] == 0.0 and np.all(plan.states[:, :, 1] == 0.0)


def test_without_input_noise_nothing_moves():
    cfg = PaperLiteralConfig(input_var=(0.0,) * 6, process_var=(0.0,) * 6)
    r = simulate_paper_linear(cfg, seed=0, duration_s=0.5)
    assert np.all(r.inputs == 0.0) and np.all(r.true_m == 0.0)
    assert r.summary["closest_m"] == pytest.approx(math.hypot(20.0, 5.0))


def test_same_seed_same_flight_other_seed_another():
    a = simulate_paper_linear(PaperLiteralConfig(), seed=4, duration_s=0.3)
    b = simulate_paper_linear(PaperLiteralConfig(), seed=4, duration_s=0.3)
    c = simulate_paper_linear(PaperLiteralConfig(), seed=5, duration_s=0.3)
    np.testing.assert_array_equal(a.true_m, b.true_m)
    assert not np.array_equal(a.true_m, c.true_m)


def test_frames_ned_and_paper():
    np.testing.assert_array_equal(ned_to_paper((20.0, 1.0, -5.0)), [20.0, -1.0, 5.0])


def test_cli_paper_linear_json_and_usage_errors(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert main(["simulate", "--model", "paper-linear", "--duration", "0.3", "--quiet",
                 "--json", str(out)]) == 0  # fmt: skip
    s = json.loads(out.read_text())
    assert s["model"] == "paper-linear" and s["target_ned_m"] == [20.0, 0.0, -5.0]
    assert s["target_paper_m"] == [20.0, 0.0, 5.0]
    for key in ("closest_m", "closest_t_s", "within_0.25_m", "distance_at_k200_m"):
        assert key in s
    assert 0.0 <= s["closest_t_s"] < 0.3
    capsys.readouterr()
    assert main(["simulate", "--model", "paper-linear", "--controller", "pid"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["offboard simulate: error: --model paper-linear flies only --controller paper"]
    bad = tmp_path / "bad.toml"
    bad.write_text("lamda = 0.5\n")
    assert main(["simulate", "--model", "paper-linear", "--paper-linear-config", str(bad)]) == 2
    assert "unknown key 'lamda'" in capsys.readouterr().err


def test_eq27_behind_the_start_dives_as_printed_or_is_held_flat():
    y = np.array([0.0, 0.0, 0.0])
    x = np.zeros((2, 12))
    x[:, 0] = [-3.0, 3.0]  # 3 m behind, 3 m ahead of the measurement, both at z = 0
    printed = _controller(reference_ts_m=3.0).distance(x, y)
    held = _controller(reference_ts_m=3.0, clamp_behind_start=True).distance(x, y)
    # r_z = 5: s(-3) = 5 (1 - e) = -8.59, s(3) = 5 (1 - 1/e) = 3.16
    np.testing.assert_allclose(printed, [5.0 * (math.e - 1.0), 5.0 * (1.0 - 1.0 / math.e)])
    np.testing.assert_allclose(held, [0.0, 5.0 * (1.0 - 1.0 / math.e)])
