"""CLI conventions (issue 16 item 1, issue 12 item 7's parser cases): negative vectors as flag
values, a required fly --target, --json - on stdout, the closest flag for a typo, help without
RST markup, ``offboard config`` TOML that loads back, and no traceback from any argv."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.cli import COMMANDS, build_parser, main, parse, subparser
from offboard.cli.args import MAX_COUNT, plain_text
from offboard.config import Config, load_config
from offboard.profiles import profile_path, shipped_profiles


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--target", "-10,5,-3"], (-10.0, 5.0, -3.0)),
        (["--target=-10,5,-3"], (-10.0, 5.0, -3.0)),
        (["--target", "-1e1,0,-3"], (-10.0, 0.0, -3.0)),
        (["--target", "-.5,-0.25,-3"], (-0.5, -0.25, -3.0)),
        (["--target", "10,5,-3"], (10.0, 5.0, -3.0)),
        (["--targ", "-10,5,-3"], (-10.0, 5.0, -3.0)),  # a unique prefix, as argparse allows
        (["--seed", "4", "--target", "-2,-2,-2", "--quiet"], (-2.0, -2.0, -2.0)),
    ],
)
@pytest.mark.parametrize("command", ["fly", "simulate"])
def test_negative_vectors_are_flag_values(command, argv, expected):
    _, args = parse([command, *argv])
    assert args.target == expected


def test_negative_start_of_simulate():
    _, args = parse(["simulate", "--start", "-1,-2,-3", "--seed", "7", "--target", "-4,0,-1"])
    assert args.start == (-1.0, -2.0, -3.0)
    assert args.target == (-4.0, 0.0, -1.0)
    assert args.seed == 7


def test_a_negative_value_after_a_switch_is_not_joined():
    # --quiet takes no value: "-1,0,0" after it stays a stray argument, reported as such
    with pytest.raises(SystemExit) as exc:
        parse(["simulate", "--quiet", "-1,0,0"])
    assert exc.value.code == 2


def test_fly_needs_a_target_and_demo_does_not(capsys):
    with pytest.raises(SystemExit) as exc:
        parse(["fly", "--connect", "udpin:127.0.0.1:14550"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--target" in err and "offboard fly --help" in err
    _, args = parse(["demo"])
    assert not hasattr(args, "target")  # the demo flies the paper's target


@pytest.mark.parametrize(
    "argv",
    [
        ["fly", "--target=--"],
        ["fly", "--target", "1,2"],
        ["fly", "--target", "1,2,nan"],
        ["fly", "--target", "1,2,3", "--particles", "99999999999999999999"],
        ["fly", "--target", "1,2,3", "--particles", str(MAX_COUNT + 1)],
        ["fly", "--target", "1,2,3", "--horizon", "1000000000"],
        ["simulate", "--particles", "1e3"],
        ["replay", "x.tlog", "--particles", "99999999999999999999"],
        ["fly", "--target", "1,2,3", "--controller=--"],
    ],
)
def test_bad_values_are_one_line_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "argv",
    [
        ["fly", "--target", "1,2,3", "--seed", "-1"],
        ["demo", "--seed", "-1"],
        ["simulate", "--seed", "-1"],
        ["replay", "x.tlog", "--seed", "-1"],
        ["compare", "--first-seed", "-1"],
    ],
)
def test_a_negative_seed_is_a_usage_error(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "expected a non-negative integer, got '-1'" in err


def test_a_mistyped_flag_names_the_closest_and_the_subcommand_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["fly", "--target", "1,2,3", "--partcles", "50"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("offboard fly: unknown flag --partcles (did you mean --particles")
    assert err.endswith("; see offboard fly --help\n") and err.count("\n") == 1


def test_a_flag_with_nothing_close_and_a_stray_value(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--zzzzzz=3"])
    assert capsys.readouterr().err == (
        "offboard simulate: unknown flag --zzzzzz; see offboard simulate --help\n"
    )
    with pytest.raises(SystemExit):
        main(["simulate", "stray"])
    assert capsys.readouterr().err == (
        "offboard simulate: unexpected argument stray; see offboard simulate --help\n"
    )


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_has_no_rst_markup(command):
    parser = build_parser()
    text = (subparser(parser, command) if command else parser).format_help()
    assert "``" not in text and ":ref:" not in text and "`" not in text, text


def test_plain_text_strips_rst():
    assert plain_text("the ``offboard`` command, :ref:`flying`, `docs`_") == (
        "the offboard command, flying, docs"
    )


def test_json_dash_puts_only_json_on_stdout(capsys):
    assert main(["simulate", "--duration", "0.3", "--json", "-"]) == 0
    out, err = capsys.readouterr()
    data = json.loads(out)  # nothing but the JSON
    assert data["steps"] == 30 and "final_distance_m" in data
    assert "PF-MPC" in err  # the human line went to stderr


def test_json_dash_of_runs(tmp_path, capsys):
    assert main(["runs", "--dir", str(tmp_path), "--json", "-"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out) == {"dir": str(tmp_path), "runs": []}
    assert "no runs" in err


@pytest.mark.parametrize("profile", [None, *shipped_profiles()])
def test_config_defaults_round_trips(profile, tmp_path, capsys):
    argv = ["config", "--defaults"] + (["--profile", profile] if profile else [])
    assert main(argv) == 0
    text = capsys.readouterr().out
    path = tmp_path / "c.toml"
    path.write_text(text, encoding="utf-8")
    expected = Config() if profile is None else load_config(profile_path(profile))
    assert load_config(path) == expected
    assert main(["config", "--config", str(path), "--out", str(tmp_path / "again.toml")]) == 0
    assert load_config(tmp_path / "again.toml") == expected
    # every key is written: the defaults' TOML names every field of every section
    assert "[planner]" in text and "horizon = " in text and "dt_s = " in text


def test_config_of_an_unknown_profile_is_one_line(capsys):
    assert main(["config", "--defaults", "--profile", "no-such-profile"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_bash_completion_names_every_command_and_parses(capsys):
    assert main(["config", "--completion", "bash"]) == 0
    script = capsys.readouterr().out
    for name in COMMANDS:
        assert f"{name})" in script
    assert "--particles" in script and "paper improved pid" in script
    bash = shutil.which("bash")
    if bash is not None:
        assert subprocess.run([bash, "-n"], input=script, text=True).returncode == 0


_TOKENS = st.sampled_from(
    ["--target", "--start", "--seed", "--particles", "--horizon", "--duration", "--quiet",
     "--json", "--controller", "--config", "--", "-", "-1", "-10,5,-3", "1,2,3", "nan", "pid",
     "1e400", "99999999999999999999", "--target=--", "--partcles", "=", "-x", ""]
)  # fmt: skip


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(list(COMMANDS)), st.lists(_TOKENS | st.text(max_size=12), max_size=8))
def test_no_argv_gives_a_traceback(command, tokens):
    """Parsing any argv of any command ends in flags or a usage error (SystemExit 2), nothing
    else."""
    try:
        parse([command, *tokens])
    except SystemExit as exc:
        help_asked = any(t in ("-h", "--help") or t.startswith("--h") for t in tokens)
        assert exc.code == 2 or (exc.code == 0 and help_asked)
