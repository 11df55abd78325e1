"""offboard identify: known answers on synthetic data and on a stub flight, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from offboard.cli import main
from offboard.config import Config, load_config
from offboard.identify import PARAMS, FlightData, IdentifyError, _Model, flight_data, identify

FIXTURES = Path(__file__).parent / "fixtures" / "pre_refactor"
TRUE = np.array([0.45, 0.04, 0.06, 0.3, 0.8, 1.2, 0.04])  # PARAMS order


def _synthetic(seed: int, noise: float) -> FlightData:
    """Commands with steps on every channel, responses from the identify model itself."""
    rng = np.random.default_rng(seed)
    n = 3000
    t = np.arange(n) * 0.01
    hold = np.repeat(rng.standard_normal((n // 25 + 1, 4)), 25, axis=0)[:n]
    thrust = 0.45 + 0.05 * hold[:, 0]
    rates = 0.4 * hold[:, 1:]
    euler = np.cumsum(0.01 * rates * 0.5, axis=0)  # a plausible attitude history
    d0 = FlightData(t, np.zeros((n, 3)), np.zeros((n, 3)), euler, thrust, rates, "ours")
    # One window spanning the whole record gives the true trajectory from the first sample.
    m = _Model(d0, window_s=t[-1], gravity_m_s2=9.807)
    om, vel = m.simulate(TRUE)
    om = om[0] + noise * rng.standard_normal((n, 3))
    vel = vel[0] + 0.2 * noise * rng.standard_normal((n, 3))
    return FlightData(t, om, vel, euler, thrust, rates, "ours")


def test_recovers_known_parameters_from_noise_free_responses() -> None:
    fit = identify(_synthetic(1, 0.0))
    got = np.array([fit.values[k] for k in PARAMS])
    assert np.allclose(got, TRUE, rtol=1e-3, atol=1e-4), dict(zip(PARAMS, got, strict=True))
    assert max(fit.residual_rms.values()) < 1e-4


def test_uncertainty_covers_the_truth_with_noise() -> None:
    fit = identify(_synthetic(2, 0.02))
    for k, true in zip(PARAMS, TRUE, strict=True):
        assert fit.std[k] > 0
        assert abs(fit.values[k] - true) < 5 * fit.std[k] + 1e-3, (k, fit.values[k], fit.std[k])
    assert 0.015 < fit.residual_rms["roll_rate"] < 0.025  # the noise we added, 0.02 rad/s


@pytest.mark.parametrize("flight", ["pid", "improved"])
def test_recovers_the_stub_vehicle(flight: str) -> None:
    """The stub flies the paper's vehicle: hover thrust m g / (4 b s_max^2) = 0.49995 and drag
    K/m = 1 / 0.42 = 2.381 1/s per axis. Tolerances: hover 0.015, drag 5 % (its rotor lag and
    rate PID are not the model's first-order loop, which the time constants absorb)."""
    fit = identify(flight_data(FIXTURES / flight / "offboard.tlog"))
    v = Config().vehicle
    assert abs(fit.values["hover_thrust"] - v.hover_thrust) < 0.015
    k_true = v.drag_n_s_m[0] / v.mass_kg
    assert abs(fit.values["drag_h_1_s"] - k_true) < 0.05 * k_true
    assert abs(fit.values["drag_v_1_s"] - k_true) < 0.05 * k_true
    assert fit.values["latency_s"] < 0.03  # lockstep: no latency beyond a step or two


def test_cli_writes_a_profile_that_loads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, js = tmp_path / "stub.toml", tmp_path / "fit.json"
    tlog = FIXTURES / "pid" / "offboard.tlog"
    assert main(["identify", str(tlog), "--out", str(out), "--json", str(js)]) == 0
    assert "hover_thrust" in capsys.readouterr().out
    cfg = load_config(out)
    fit = json.loads(js.read_text())
    assert math.isclose(
        cfg.vehicle.hover_thrust, fit["parameters"]["hover_thrust"]["value"], rel_tol=1e-9
    )
    assert cfg.controller == "pid"  # the rest from the flight's run.json
    assert main(["simulate", "--profile", str(out), "--duration", "1", "--quiet"]) == 0


def test_cli_bad_log_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "x.tlog"
    bad.write_bytes(b"\x00" * 100)
    assert main(["identify", str(bad)]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err
    assert main(["identify", str(tmp_path / "missing.tlog")]) == 2


def test_too_short_is_refused() -> None:
    d = _synthetic(3, 0.0)
    short = FlightData(
        d.t_s[:20],
        d.rates_frd_rad_s[:20],
        d.vel_ned_m_s[:20],
        d.euler_rad[:20],
        d.cmd_thrust[:20],
        d.cmd_rates_frd_rad_s[:20],
        "ours",
    )
    with pytest.raises(IdentifyError, match="at least 50"):
        identify(short)


def test_progress_counts_evaluations_up_to_the_budget_and_ends_complete() -> None:
    seen: list[tuple[int, int]] = []
    data = flight_data(FIXTURES / "pid" / "offboard.tlog")
    plain = identify(data)
    tracked = identify(data, progress=lambda done, total: seen.append((done, total)))
    assert tracked.values == plain.values  # watching does not change the fit
    totals = {t for _, t in seen}
    assert totals == {3 * 100 * len(PARAMS)}
    dones = [d for d, _ in seen]
    assert dones == sorted(dones) and dones[-1] == seen[-1][1] and len(seen) > 3
