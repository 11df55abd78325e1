"""Configuration: paper defaults, TOML round trip, unknown keys and bad values named."""

from __future__ import annotations

from pathlib import Path

import pytest

from offboard.config import (
    Config,
    ConfigError,
    config_from_dict,
    config_from_record,
    load_config,
    to_toml,
)


def test_defaults_are_the_papers_values() -> None:
    c = Config()
    v = c.vehicle
    assert (c.dt_s, v.mass_kg, v.arm_length_m, v.gravity_m_s2) == (0.01, 0.420, 0.21, 9.807)
    assert v.inertia_kg_m2 == (5.136e-3, 5.136e-3, 10.16e-3)
    assert v.drag_n_s_m == (1.0, 1.0, 1.0) and v.rot_drag_n_m_s == (1.0, 1.0, 1.0)
    assert (c.planner.horizon, c.filter.particles, c.planner.lam, c.planner.sigma_d2) == (
        40,
        20,
        0.46,
        0.03,
    )
    # Sigma_v, Sigma_w, Sigma_u: the paper's x and z values, extended to the east axis.
    assert c.noise.process_var[:3] == (0.03, 0.03, 0.03)
    assert c.noise.measurement_var[:3] == (0.001, 0.001, 0.001)
    assert c.planner.input_var[0] == c.planner.input_var[2] == 10.5
    assert c.planner.input_var[4] == 6.0


def test_toml_round_trip(tmp_path: Path) -> None:
    c = config_from_dict({"filter": {"particles": 77}, "controller": "paper"})
    f = tmp_path / "c.toml"
    f.write_text(to_toml(c))
    assert load_config(f) == c


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"planner": {"horizn": 3}}, "planner.horizn"),
        ({"bogus": 1}, "bogus"),
        ({"vehicle": {"mass_kg": -1.0}}, "vehicle.mass_kg"),
        ({"vehicle": {"inertia_kg_m2": [1.0, 2.0]}}, "vehicle.inertia_kg_m2"),
        ({"filter": {"particles": 2.5}}, "filter.particles"),
        ({"filter": {"resampling": "magic"}}, "filter.resampling"),
        ({"planner": "x"}, "planner"),
        ({"controller": "magic"}, "controller"),
    ],
)
def test_bad_config_names_the_key(data: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        config_from_dict(data)


def test_a_recorded_configuration_replays_with_the_defaults_it_flew_with():
    # improved.rollout_trig became "poly" in 0.2.0: a run.json of 0.1.0 (or of unknown version)
    # that lacks the key flew "libm"; one of 0.2.0 lacking it, today's default; a key the record
    # names is kept whatever the version
    assert Config().improved.rollout_trig == "poly"
    assert config_from_record({}, "0.1.0").improved.rollout_trig == "libm"
    assert config_from_record({"improved": {"step_s": 0.05}}, None).improved.rollout_trig == "libm"
    assert config_from_record({}, "0.2.0").improved.rollout_trig == "poly"
    assert config_from_record({}, "0.10.1").improved.rollout_trig == "poly"
    assert config_from_record({}, "garbage").improved.rollout_trig == "libm"
    kept = {"improved": {"rollout_trig": "poly"}}
    assert config_from_record(kept, "0.1.0").improved.rollout_trig == "poly"
    with pytest.raises(ConfigError, match="improved"):  # a malformed record is still refused
        config_from_record({"improved": 3}, "0.1.0")
