"""Vehicle profiles: shipped names, hover_thrust as the input of the thrust constant, layering."""

from __future__ import annotations

import argparse
import math

import pytest

from offboard.cli import main
from offboard.cli.args import UsageError, config_from_args, thrust_scale_given
from offboard.config import Config, ConfigError, config_from_dict, load_config, to_toml
from offboard.model.params import VehicleParams, thrust_coeff_for_hover
from offboard.profiles import profile_path, shipped_profiles


def _args(**kw: object) -> argparse.Namespace:
    base = {"config": None, "profile": None, "particles": None, "horizon": None}
    base.update(kw)
    return argparse.Namespace(**base)


def test_the_three_profiles_are_shipped() -> None:
    assert {"paper", "px4-sih-quadx", "arducopter-sitl"} <= set(shipped_profiles())
    for name in shipped_profiles():
        path = profile_path(name)
        assert path is not None and path.is_file()
        load_config(path)  # every shipped profile loads


def test_paper_profile_is_the_default_config_bit_for_bit() -> None:
    cfg = config_from_args(_args(profile="paper"))
    assert cfg == Config()
    assert cfg.vehicle.thrust_coeff_n_s2 == 2.06e-6
    assert cfg.vehicle.hover_thrust == Config().vehicle.hover_thrust


@pytest.mark.parametrize(("name", "hover"), [("px4-sih-quadx", 0.49), ("arducopter-sitl", 0.37)])
def test_hover_thrust_determines_the_thrust_constant(name: str, hover: float) -> None:
    v = config_from_args(_args(profile=name)).vehicle
    assert math.isclose(v.hover_thrust, hover, rel_tol=1e-12)
    b = thrust_coeff_for_hover(v.mass_kg, v.gravity_m_s2, v.max_rotor_speed_rad_s, hover)
    assert v.thrust_coeff_n_s2 == b


def test_round_trip_through_toml_is_exact(tmp_path) -> None:  # type: ignore[no-untyped-def]
    cfg = config_from_args(_args(profile="px4-sih-quadx"))
    p = tmp_path / "c.toml"
    p.write_text(to_toml(cfg))
    assert load_config(p) == cfg


def test_config_is_applied_over_the_profile(tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "over.toml"
    p.write_text("[vehicle]\nmax_rate_rad_s = [1.0, 1.0, 0.2]\n[filter]\nparticles = 7\n")
    cfg = config_from_args(_args(profile="px4-sih-quadx", config=str(p)))
    assert cfg.vehicle.max_rate_rad_s == (1.0, 1.0, 0.2)
    assert cfg.filter.particles == 7
    assert cfg.vehicle.mass_kg == 1.0  # from the profile
    assert math.isclose(cfg.vehicle.hover_thrust, 0.49, rel_tol=1e-12)


def test_profile_by_path_and_thrust_scale_detection(tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "my.toml"
    p.write_text("[vehicle]\nmass_kg = 2.0\nhover_thrust = 0.6\n")
    assert math.isclose(config_from_args(_args(profile=str(p))).vehicle.hover_thrust, 0.6)
    assert thrust_scale_given(_args(profile=str(p)))
    q = tmp_path / "rates.toml"
    q.write_text("[vehicle]\nmax_rate_rad_s = [1.0, 1.0, 0.2]\n")
    assert not thrust_scale_given(_args(profile=str(q)))
    assert not thrust_scale_given(_args())


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[vehicle]\nhover_thrust = 0.5\nthrust_coeff_n_s2 = 1e-6\n", "not both"),
        ("[vehicle]\nhover_thrust = 1.5\n", "vehicle.hover_thrust"),
        ("[vehicle]\nhover_thrust = true\n", "vehicle.hover_thrust"),
        ("[link]\ntelemetry_rate_hz = -1\n", "link.telemetry_rate_hz"),
        ("[link]\nrate = 1\n", "link.rate"),
    ],
)
def test_bad_profile_values_are_one_line_errors(text: str, words: str) -> None:
    import tomllib

    with pytest.raises(ConfigError, match=words.replace(".", r"\.")):
        config_from_dict(tomllib.loads(text))


def test_unknown_profile_names_the_shipped_ones() -> None:
    with pytest.raises(UsageError, match="px4-sih-quadx"):
        config_from_args(_args(profile="no-such-vehicle"))


def test_cli_unknown_profile_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--profile", "nope", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--profile nope" in err


def test_thrust_coeff_for_hover_inverts_hover_thrust() -> None:
    v = VehicleParams(
        mass_kg=1.3,
        thrust_coeff_n_s2=thrust_coeff_for_hover(1.3, 9.807, 900.0, 0.42),
        max_rotor_speed_rad_s=900.0,
    )
    assert math.isclose(v.hover_thrust, 0.42, rel_tol=1e-12)


def test_paper_profile_replays_a_recorded_flight_command_for_command(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json
    from pathlib import Path

    tlog = Path(__file__).parent / "fixtures" / "generic_target" / "pid" / "offboard.tlog"
    out = tmp_path / "r.json"
    argv = [
        "replay",
        str(tlog),
        "--profile",
        "paper",
        "--controller",
        "pid",
        "--out",
        str(tmp_path / "o"),
        "--json",
        str(out),
        "--quiet",
    ]
    assert main(argv) == 0
    r = json.loads(out.read_text())
    assert r["commands_compared"] == 599 and r["commands_matched"] == 599


def test_replay_refuses_profile_and_config_together(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", "x.tlog", "--profile", "paper", "--config", "c.toml"]) == 2
    assert "not both" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["arducopter-sitl", "px4-sih-quadx"])
def test_sitl_profiles_hold_the_target_on_their_model(name: str) -> None:
    # The 5 m leg of the real-autopilot benchmark with the profile's model as the truth: with
    # the 2 s default horizon arducopter-sitl wandered 0.6-1.2 m around the target (0 of 4
    # seeds within 15 s); its 1 s horizon and terminal-speed cost hold it (docs/controllers.md).
    import numpy as np

    from offboard.simulate import simulate

    cfg = config_from_args(_args(profile=name))
    target = (5.0, 0.0, -3.0)
    r = simulate(cfg, target, 0, 15.0, (0.0, 0.0, -3.0))
    assert r.summary["reached"] and r.summary["time_to_target_s"] <= 15.0
    last_5_s = r.t_s >= 10.0
    dist = np.linalg.norm(r.true_ned_m[last_5_s] - np.asarray(target), axis=1)
    assert dist.max() < 0.5
