"""The headless closed loop on the paper's scenario, and the simulate command's contract."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import offboard

from offboard.config import Config, with_overrides
from offboard.simulate import simulate

SEEDS = range(10)


def _fly(controller: str, seed: int) -> dict:
    cfg = with_overrides(
        Config(), controller=controller, **{"filter.particles": 20, "planner.horizon": 40}
    )
    return simulate(cfg, (20.0, 0.0, -5.0), seed=seed, duration_s=15.0).summary


def _check_sane(s: dict) -> None:
    assert 0.0 <= s["min_thrust"] <= s["max_thrust"] <= 1.0
    assert s["nan_commands"] == 0
    assert s["states_finite"]


@pytest.mark.slow
def test_improved_pf_mpc_reaches_paper_target_within_15_s() -> None:
    results = [_fly("improved", seed) for seed in SEEDS]
    for s in results:
        _check_sane(s)
    reached = [s["reached"] and s["time_to_target_s"] <= 15.0 for s in results]
    assert sum(reached) >= 9, [
        (s["seed"], s["time_to_target_s"], s["final_distance_m"]) for s in results
    ]


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="the paper's planner as written (one best particle, random walk around the last "
    "input, 0.4 s horizon) does not steer this thrust-and-rate vehicle to the target in 15 s; "
    "see docs/paper.md, 'What the paper's planner achieves'",
)
def test_paper_pf_mpc_as_written_reaches_paper_target_within_15_s() -> None:
    # Same assertion as over all seeds, but the sweep stops once 9 of 10 is out of reach: the
    # verdict is then certain and the remaining seeds cannot change it.
    needed = 9
    results = []
    for seed in SEEDS:
        s = _fly("paper", seed)
        _check_sane(s)  # sanity holds even where the target is not reached
        results.append(s)
        misses = sum(not (r["reached"] and r["time_to_target_s"] <= 15.0) for r in results)
        if misses > len(SEEDS) - needed:
            break
    reached = sum(s["reached"] and s["time_to_target_s"] <= 15.0 for s in results)
    assert reached + (len(SEEDS) - len(results)) >= needed  # the best the unflown seeds allow
    assert reached >= needed


def test_simulate_is_deterministic_for_a_seed() -> None:
    cfg = Config()
    a = simulate(cfg, seed=3, duration_s=0.5)
    b = simulate(cfg, seed=3, duration_s=0.5)
    c = simulate(cfg, seed=4, duration_s=0.5)
    np.testing.assert_array_equal(a.commands, b.commands)
    assert not np.array_equal(a.commands, c.commands)


def test_simulate_command_writes_the_json_contract_and_csv(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    j, c = tmp_path / "s.json", tmp_path / "s.csv"
    r = offboard(capsys, "simulate", "--duration", "1", "--seed", "5", "--particles", "30",
                 "--horizon", "10", "--json", str(j), "--csv", str(c), "--quiet")  # fmt: skip
    assert r.returncode == 0, r.stderr
    s = json.loads(j.read_text())
    for key in ("reached", "time_to_target_s", "final_distance_m", "max_thrust", "min_thrust",
                "nan_commands", "seed", "steps"):  # fmt: skip
        assert key in s
    assert set(s["controller_step_ms"]) >= {"p50", "p99"}
    assert s["seed"] == 5 and s["steps"] == 100 and s["particles"] == 30 and s["horizon"] == 10
    assert s["reached"] is False and s["time_to_target_s"] is None  # 1 s is too short for 20 m
    rows = list(csv.DictReader(c.open()))
    assert len(rows) == 100
    for col in (
        "t_s",
        "true_n_m",
        "est_n_m",
        "meas_n_m",
        "thrust",
        "p_rad_s",
        "q_rad_s",
        "r_rad_s",
    ):
        assert col in rows[0]


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", "--target", "20,0"],
        ["simulate", "--target", "nan,0,0"],
        ["simulate", "--particles", "0"],
        ["simulate", "--duration", "-1"],
        ["simulate", "--bogus"],
        ["simulate", "--controller", "magic"],
    ],
)
def test_bad_flags_are_one_line_usage_errors(
    args: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    r = offboard(capsys, *args)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_bad_config_file_is_one_line_error_naming_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[planner]\nhorizn = 3\n")
    r = offboard(capsys, "simulate", "--config", str(f))
    assert r.returncode == 2 and "planner.horizn" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    f.write_text("this is = = not toml")
    r = offboard(capsys, "simulate", "--config", str(f))
    assert r.returncode == 2 and "not valid TOML" in r.stderr
    r = offboard(capsys, "simulate", "--config", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and "not found" in r.stderr


@pytest.mark.parametrize("target", [(10.0, -8.0, -3.0), (0.0, 0.0, -5.0), (-6.0, 6.0, 2.0)])
def test_improved_reaches_3d_targets(target: tuple[float, float, float]) -> None:
    # The reference of eq. 27 generalized along the horizontal line to the target, including the
    # degenerate straight-up case and a target below the start.
    s = simulate(Config(), target, seed=1, duration_s=15.0).summary
    _check_sane(s)
    assert s["reached"], s
