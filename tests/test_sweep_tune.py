"""offboard tune on tiny budgets: it refuses the benchmark seeds, never returns worse than where
it started, and writes a profile that simulate and compare load."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from offboard.cli import main
from offboard.compare import Executor
from offboard.config import Config, load_config
from offboard.sim.scenarios import SCENARIOS
from offboard.tune import SPACES, check_tuning_seeds, population_plan, tune


def test_benchmark_seeds_are_refused() -> None:
    check_tuning_seeds([100, 101])
    with pytest.raises(ValueError, match="overlap the benchmark seeds"):
        check_tuning_seeds([8, 9, 10])
    with pytest.raises(ValueError):
        check_tuning_seeds([-1])


def test_cli_refuses_overlap_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code = main(["tune", "--controller", "pid", "--first-seed", "5", "--seeds", "2",
                 "--out", str(tmp_path / "p.toml")])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "5..6 overlap the benchmark seeds 0..9" in err[0]
    assert not (tmp_path / "p.toml").exists()


def test_population_plan_spends_the_budget() -> None:
    assert population_plan(5, 4) == (5, 0)
    assert population_plan(40, 4) == (16, 1)
    assert population_plan(160, 4) == (16, 9)


def test_pid_tune_scores_no_worse_than_its_start_and_the_profile_loads(tmp_path: Path) -> None:
    out, js = tmp_path / "pid.toml", tmp_path / "pid.json"
    code = main(["tune", "--controller", "pid", "--scenarios", "paper", "--seeds", "2",
                 "--duration", "2", "--evaluations", "6", "--quiet",
                 "--out", str(out), "--json", str(js)])  # fmt: skip
    assert code == 0
    data = json.loads(js.read_text())
    assert data["seeds"] == [100, 101] and len(data["candidates"]) == 6
    assert data["candidates"][0]["overrides"]["pid.vel_p"] == list(Config().pid.vel_p)
    assert data["best_score"] == min(c["score"] for c in data["candidates"])
    assert data["best_score"] <= data["base_score"] == data["candidates"][0]["score"]
    cfg = load_config(out)
    assert cfg.controller == "pid"
    assert list(cfg.pid.vel_p) == data["best_overrides"]["pid.vel_p"]
    # the profile flies: simulate and compare take it with --config
    assert main(["simulate", "--config", str(out), "--duration", "0.5"]) == 0
    res = tmp_path / "cmp.json"
    assert main(["compare", "--config", str(out), "--controllers", "pid", "--scenarios",
                 "paper", "--seeds", "1", "--duration", "0.5", "--quiet",
                 "--json", str(res)]) == 0  # fmt: skip
    assert json.loads(res.read_text())["results"]["pid"]["paper"]["reached_fraction"] == 0.0


def test_improved_tune_keeps_its_parameters_in_range() -> None:
    r = tune(Config(), "improved", [SCENARIOS["paper"]], [100], Executor(),
             evaluations=5, duration_s=0.5)  # fmt: skip
    assert len(r.candidates) == 5 and r.flights == 5
    for c in r.candidates:
        assert isinstance(c.overrides["planner.horizon"], int)
        for p in SPACES["improved"]:
            v = c.overrides[p.key]
            factor = v[0] / Config().improved.noise_std[0] if p.factor else v
            assert p.low - 1e-6 <= factor <= p.high + 1e-6, (p.key, v)
    assert r.best.controller == "improved"
    assert r.best_score <= r.base_score
