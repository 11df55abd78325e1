"""The comparison's parts against known answers: metrics, aggregation, the simulated World,
the disturbance observer, and the JSON contract of ``offboard compare``."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import offboard

from offboard.compare import aggregate, reference_of
from offboard.config import Config, with_overrides
from offboard.estimation.disturbance import DisturbanceObserver
from offboard.metrics import rms, saturated_fraction, total_variation_per_s
from offboard.sim.scenarios import SCENARIOS
from offboard.sim.world import World
from offboard.simulate import simulate

LO = np.array([0.0, -0.4, -0.4, -0.05])
HI = np.array([1.0, 0.4, 0.4, 0.05])


def test_saturated_fraction_counts_commands_with_any_component_at_a_limit() -> None:
    c = np.array([
        [0.5, 0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],  # thrust at its top
        [0.5, -0.4, 0.0, 0.0],  # roll rate at its bottom
        [0.5, 0.39, 0.0, 0.048],  # 1.25 % and 2 % of the range inside: not at a limit
        [0.5, 0.0, 0.395, 0.0],  # 0.6 % of the range inside: pressed against it
        [0.005, 0.0, 0.0, 0.0],  # thrust 0.5 % above zero
    ])  # fmt: skip
    assert saturated_fraction(c, LO, HI) == pytest.approx(4 / 6)
    assert saturated_fraction(np.empty((0, 4)), LO, HI) == 0.0


def test_total_variation_is_the_sum_of_absolute_changes_per_second() -> None:
    c = np.array([[0.5, 0.0, 0.0, 0.0], [0.6, 0.1, 0.0, 0.0], [0.5, 0.1, -0.2, 0.0]])
    # |0.1| + |0.1| + |-0.1| + |-0.2| = 0.5 over 2 s
    assert total_variation_per_s(c, 2.0) == pytest.approx(0.25)
    assert total_variation_per_s(c[:1], 2.0) == 0.0


def test_rms() -> None:
    assert rms(np.array([3.0, -3.0, 3.0, -3.0])) == pytest.approx(3.0)
    assert rms(np.array([])) == 0.0


def _figures(reached: bool, t: float, final: float) -> dict:
    f = {name: final for name in ("rms_path_error_m", "final_distance_m", "max_thrust",
                                  "saturated_fraction", "input_total_variation",
                                  "controller_step_ms")}  # fmt: skip
    return {"reached": reached, "time_to_target_s": t, **f}


def test_aggregate_worst_is_the_largest_and_mean_the_mean() -> None:
    runs = [_figures(True, 8.0, 0.1), _figures(False, 20.0, 3.0), _figures(True, 11.0, 0.2)]
    agg = aggregate(runs)
    assert agg["reached_fraction"] == pytest.approx(2 / 3)
    t = agg["time_to_target_s"]
    assert (t["mean"], t["worst"]) == (pytest.approx(13.0), 20.0)
    assert t["interval"][0] <= 13.0 <= t["interval"][1]  # bootstrap interval of the mean
    assert agg["final_distance_m"]["worst"] == 3.0
    assert agg["final_distance_m"]["mean"] == pytest.approx(1.1)


def test_reference_of_the_far_scenario_starts_and_ends_where_it_should() -> None:
    sc = SCENARIOS["far"]
    assert math.dist(sc.start_ned_m, sc.target_ned_m) == pytest.approx(50.0)
    ref = reference_of(Config(), sc)
    d = ref.distance(np.array([sc.start_ned_m, sc.target_ned_m], dtype=float))
    assert np.all(d < 1e-4)


def test_lossy_world_drops_a_fifth_of_the_samples_and_delays_the_rest() -> None:
    cfg = with_overrides(Config(), controller="pid")
    r = simulate(cfg, seed=3, duration_s=10.0, world=World(telemetry_loss=0.2, latency_s=0.03))
    assert not r.sent[:3].any() and r.sent[3]  # 30 ms = 3 steps of 10 ms before the first
    assert r.sent.mean() == pytest.approx(0.8, abs=0.03)
    # Between deliveries the vehicle holds the last command.
    held = ~r.sent[1:] & r.sent[:-1]
    k = int(np.flatnonzero(held)[0]) + 1
    np.testing.assert_array_equal(r.commands[k], r.commands[k - 1])


def test_every_controller_meets_the_same_wind_and_noise_for_a_seed() -> None:
    world = SCENARIOS["wind"].world
    runs = [simulate(with_overrides(Config(), controller=c), seed=5, duration_s=1.0, world=world)
            for c in ("pid", "paper")]  # fmt: skip
    np.testing.assert_array_equal(runs[0].wind_ned_m_s, runs[1].wind_ned_m_s)
    noise = [r.meas_ned_m - r.true_ned_m for r in runs]
    np.testing.assert_allclose(noise[0], noise[1], atol=1e-12)
    assert not np.allclose(runs[0].commands, runs[1].commands)


def test_gusts_have_the_stated_spread_around_the_steady_wind() -> None:
    world = World(wind_ned_m_s=(0.0, 3.0, 0.0), gust_std_m_s=(0.5, 0.5, 0.25),
                  gust_time_constant_s=0.2)  # fmt: skip
    r = simulate(with_overrides(Config(), controller="pid"), seed=1, duration_s=60.0, world=world)
    w = r.wind_ned_m_s
    np.testing.assert_allclose(w.mean(axis=0), [0.0, 3.0, 0.0], atol=0.1)
    np.testing.assert_allclose(w.std(axis=0), [0.5, 0.5, 0.25], rtol=0.15)


def test_a_hovering_vehicle_drifts_downwind_at_the_wind_speed() -> None:
    """Drag K(v - w) carries the vehicle downwind before the controller, which only sees it
    through the filter, leans against it (no gusts)."""
    cfg = Config()
    wind = (2.0, 0.0, 0.0)
    r = simulate(cfg, target_ned_m=(0.0, 0.0, 0.0), seed=0, duration_s=1.0,
                 world=World(wind_ned_m_s=wind, gust_std_m_s=(0.0, 0.0, 0.0)))  # fmt: skip
    v_north = np.diff(r.true_ned_m[:, 0]) / cfg.dt_s
    # time constant m/K = 0.42 s: untouched, 90 % of the wind after 1 s; with the controller
    # leaning up to 0.2 rad into it, 1.35-1.61 m/s over seeds 0-3 (either backend)
    assert 1.2 < np.mean(v_north[-10:]) < 2.1


def test_disturbance_observer_converges_to_a_constant_push() -> None:
    """A filter that misses an acceleration a - d: each update pulls the velocity by (a - d) dt,
    so d_n = a (1 - (1 - dt / tau)^n)."""
    obs = DisturbanceObserver(time_constant_s=0.5, max_m_s2=8.0)
    a, dt = np.array([0.0, 3.0, -1.0]), 0.01
    for _ in range(500):
        obs.update(np.zeros(3), (a - obs.accel_ned_m_s2) * dt)
    # d converges geometrically with rate dt / tau per update
    np.testing.assert_allclose(obs.accel_ned_m_s2, a * (1 - (1 - dt / 0.5) ** 500), rtol=1e-9)
    obs.update(np.zeros(3), np.array([np.nan, 0.0, 0.0]))
    assert np.all(np.isfinite(obs.accel_ned_m_s2))
    big = DisturbanceObserver(0.1, 2.0)
    for _ in range(100):
        big.update(np.zeros(3), np.array([1.0, -1.0, 0.0]))
    np.testing.assert_array_equal(big.accel_ned_m_s2, [2.0, -2.0, 0.0])
    big.reset()
    np.testing.assert_array_equal(big.accel_ned_m_s2, 0.0)


def test_improved_estimates_the_extra_weight_of_a_heavier_vehicle() -> None:
    """20 % more mass: hovering needs F = 1.2 m g, which the model takes for F / m = 1.2 g up,
    so the observer's vertical estimate tends to +0.2 g (down), 2 m/s^2; altitude is held."""
    cfg = Config()
    r = simulate(cfg, target_ned_m=(0.0, 0.0, -2.0), seed=4, duration_s=12.0,
                 world=World(mass_factor=1.2))  # fmt: skip
    g_extra = 0.2 * cfg.vehicle.gravity_m_s2
    assert r.disturbance_ned_m_s2[-200:, 2].mean() == pytest.approx(g_extra, abs=0.3)
    np.testing.assert_allclose(r.disturbance_ned_m_s2[-200:, :2].mean(axis=0), 0.0, atol=0.5)
    assert abs(r.true_ned_m[-200:, 2].mean() + 2.0) < 0.3
    pid = simulate(with_overrides(cfg, controller="pid"), seed=4, duration_s=1.0)
    np.testing.assert_array_equal(pid.disturbance_ned_m_s2, 0.0)


def _compare(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "offboard", "compare", "--controllers", "paper,improved,pid",
         "--scenarios", "paper,wind", "--seeds", "2", "--duration", "1", "--quiet", *extra],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )  # fmt: skip


@pytest.mark.slow  # a sweep: 3 controllers x 2 scenarios x 2 seeds, twice, in subprocesses
def test_compare_json_contract_and_jobs_do_not_change_the_figures(tmp_path: Path) -> None:
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    r1 = _compare(tmp_path, "--json", str(one))
    plots = tmp_path / "plots"
    r2 = _compare(tmp_path, "--json", str(two), "--jobs", "2", "--plot", str(plots))
    assert r1.returncode == 0, r1.stderr
    assert r2.returncode == 0, r2.stderr
    # Either the plots are written or one line says why not (matplotlib is optional).
    pngs = sorted(p.name for p in plots.glob("*.png")) if plots.exists() else []
    assert pngs == ["boxes_paper.png", "boxes_wind.png", "paths_paper.png", "paths_wind.png"] or (
        "matplotlib is not installed" in r2.stderr and len(r2.stderr.strip().splitlines()) == 1
    )
    d1, d2 = json.loads(one.read_text()), json.loads(two.read_text())
    assert d1["seeds"] == [0, 1]
    assert set(d1["results"]) == {"paper", "improved", "pid"}
    names = ("time_to_target_s", "rms_path_error_m", "final_distance_m", "max_thrust",
             "saturated_fraction", "input_total_variation", "controller_step_ms")  # fmt: skip
    for c, by_s in d1["results"].items():
        assert set(by_s) == {"paper", "wind"}
        for s, fig in by_s.items():
            assert isinstance(fig["reached_fraction"], float)
            for n in names:
                assert fig[n]["worst"] >= fig[n]["mean"] >= 0.0
                if n != "controller_step_ms":
                    assert fig[n] == d2["results"][c][s][n], (c, s, n)
            # 1 s flights never reach a target 20 m away: the duration counts
            t = fig["time_to_target_s"]
            assert (t["mean"], t["worst"], t["interval"]) == (1.0, 1.0, [1.0, 1.0])
            lo, hi = fig["reached_interval"]
            assert lo == pytest.approx(0.0, abs=1e-12) and 0.6 < hi < 0.7  # Wilson, 0 of 2
    # additive keys: every seed's figures and the paired tests
    assert [r["seed"] for r in d1["per_seed"]["pid"]["wind"]] == [0, 1]
    assert d1["paired_tests"]["wind"]["improved vs pid"]["rms_path_error_m"]["pairs"] == 2
    assert d1["paired_tests"] == d2["paired_tests"]


@pytest.mark.parametrize(
    ("flag", "value", "needle"),
    [
        ("--controllers", "paper,lqr", "unknown controller 'lqr'"),
        ("--scenarios", "paper,storm", "unknown scenario 'storm'"),
        ("--seeds", "0", "--seeds"),
    ],
)
def test_compare_bad_names_are_one_line_errors(
    flag: str, value: str, needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    r = offboard(capsys, "compare", flag, value)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr


def test_longest_flights_go_to_the_workers_first_in_order_otherwise() -> None:
    from offboard.compare import Flight, longest_first
    from offboard.config import Config
    from offboard.sim.scenarios import SCENARIOS

    cfg = Config()
    flights = [Flight("pid", SCENARIOS[n], 0) for n in ("paper", "far", "wind", "envelope")]
    tasks = [(cfg, f, None) for f in flights]
    assert longest_first(tasks) == [1, 3, 0, 2]  # 40 s, 25 s, then the 20 s ones in order
    assert longest_first([(cfg, f, 1.0) for f in flights]) == [0, 1, 2, 3]  # --duration
