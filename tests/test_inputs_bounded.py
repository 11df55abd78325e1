"""Issue 12, items 6 and 7, by example: memory estimated before it is allocated and refused in one
line (every command that builds a controller), file inputs that are not regular files refused
without blocking, the inputs that used to raise, and the top-level guard (exit 70)."""

from __future__ import annotations

import json
import os
import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from test_replay_build import flight_records, write_tlog

import sitl_stub.__main__ as stub_main
from offboard import resources
from offboard.cli import main
from offboard.config import Config, ConfigError, load_config, with_overrides
from offboard.interfaces import Observation
from offboard.protocol.tlog import walk_records

FIXTURES = Path(__file__).parent / "fixtures" / "generic_target"  # this version's numerics
PRE_REFACTOR = FIXTURES.parent / "pre_refactor"  # a log whose first third ends before OFFBOARD
LIMIT_FLAG = "--max-memory-gb"


def one_error_line(capsys, prog: str = "offboard") -> str:
    """The single stderr line of a refused input (no traceback, not the internal-error guard)."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(prog) and ": error: " in lines[0], err
    assert "internal error" not in err and "Traceback" not in err, err
    return lines[0]


@pytest.fixture
def default_limit(monkeypatch):
    """The machine's default limit, whatever the environment says."""
    monkeypatch.delenv(resources.ENV_MAX_MEMORY_GB, raising=False)


# --- the memory model ------------------------------------------------------------------------


def _measured_controller_peak(cfg: Config) -> int:
    from offboard.controller import make_controller

    make_controller(cfg, np.zeros(3), 0)  # compiled kernels loaded before measuring
    tracemalloc.start()
    try:
        c = make_controller(cfg, np.array([20.0, 0.0, -5.0]), 0)
        for k in range(3):
            c.update(Observation(0.01 * k, np.zeros(3), np.zeros(3), np.zeros(3)))
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("controller", ["paper", "improved", "pid"])
def test_the_controller_estimate_bounds_what_it_allocates(controller):
    cfg = with_overrides(
        Config(), **{"controller": controller, "filter.particles": 2000, "planner.horizon": 30}
    )
    measured = _measured_controller_peak(cfg)
    estimate = resources.controller_bytes(cfg)
    assert measured <= estimate <= 1.5 * measured, (measured, estimate)


def test_the_simulate_estimate_bounds_what_it_allocates():
    from offboard.simulate import simulate

    cfg = with_overrides(Config(), controller="pid")
    simulate(cfg, duration_s=0.1)  # warm
    for duration_s in (5.0, 15.0):
        tracemalloc.start()
        try:
            simulate(cfg, duration_s=duration_s)
            measured = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        estimate = resources.simulate_bytes(cfg, duration_s)
        assert measured <= estimate <= 3 * measured, (duration_s, measured, estimate)


def test_the_default_limit_is_half_the_machine_and_the_variable_moves_it(monkeypatch):
    monkeypatch.delenv(resources.ENV_MAX_MEMORY_GB, raising=False)
    limit, source = resources.memory_limit_bytes()
    assert limit == pytest.approx(0.5 * resources.machine_memory_bytes())
    assert "half this machine" in source
    monkeypatch.setenv(resources.ENV_MAX_MEMORY_GB, "2.5")
    assert resources.memory_limit_bytes()[0] == 2.5e9


# --- refused in the place every command shares: the Config --------------------------------------


def test_a_config_whose_controller_does_not_fit_is_a_config_error(default_limit, monkeypatch):
    with pytest.raises(resources.ResourceLimitError, match=LIMIT_FLAG) as info:
        with_overrides(Config(), **{"filter.particles": 10**7})
    assert "filter.particles = 10000000" in str(info.value) and " GB" in str(info.value)
    assert isinstance(info.value, ConfigError)
    monkeypatch.setenv(resources.ENV_MAX_MEMORY_GB, "1000")  # the limit lifted: accepted
    assert with_overrides(Config(), **{"filter.particles": 10**7}).filter.particles == 10**7


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--particles", "10000000"],
        ["simulate", "--horizon", "50000000"],
        ["demo", "--particles", "10000000"],
        ["fly", "--connect", "udpin:127.0.0.1:0", "--target", "1,0,-1", "--particles", "10000000"],
        ["bench", "--quick", "--particles", "10000000"],
        ["replay", str(FIXTURES / "improved" / "offboard.tlog"), "--particles", "10000000"],
        ["compare", "--scenarios", "paper", "--seeds", "1", "--config", "{big}"],
        ["tune", "--controller", "improved", "--evaluations", "5", "--config", "{big}"],
        ["identify", str(FIXTURES / "pid" / "offboard.tlog"), "--config", "{big}"],
    ],
    ids=lambda a: a[0] + ("-" + a[-2] if a[0] == "simulate" else ""),
)
def test_every_command_refuses_a_controller_that_does_not_fit(
    argv, tmp_path, capsys, default_limit
):
    big = tmp_path / "big.toml"
    big.write_text("[filter]\nparticles = 10000000\n")
    argv = [a.replace("{big}", str(big)) for a in argv]
    if argv[0] in ("tune", "identify", "replay"):
        argv += ["--out", str(tmp_path / "out.toml" if argv[0] != "replay" else tmp_path / "o")]
    assert main(argv) == 2
    line = one_error_line(capsys)
    assert "needs about" in line and LIMIT_FLAG in line and "GB of memory" in line


def test_the_flag_lifts_and_lowers_the_limit(tmp_path, capsys, default_limit):
    out = tmp_path / "s.json"
    assert main(["simulate", "--duration", "0.2", "--quiet", "--json", str(out)]) == 0
    assert main(["simulate", "--duration", "0.2", "--quiet", LIMIT_FLAG, "0.0001"]) == 2
    assert "over the limit of 0.000 GB" in one_error_line(capsys)
    assert resources.ENV_MAX_MEMORY_GB not in os.environ  # restored after the command
    for bad in ("nan", "-1", "0", "1e9"):
        with pytest.raises(SystemExit) as info:
            main(["simulate", LIMIT_FLAG, bad])
        assert info.value.code == 2
        assert "expected a number of GB" in one_error_line(capsys)


def test_simulate_of_a_billion_seconds_is_refused_before_allocating(capsys, default_limit):
    assert main(["simulate", "--duration", "1e9"]) == 2
    line = one_error_line(capsys)
    assert "1e+11 steps" in line and LIMIT_FLAG in line


def test_a_huge_integer_in_toml_is_one_line(tmp_path, capsys, default_limit):
    f = tmp_path / "c.toml"
    f.write_text("[filter]\nparticles = 99999999999999999999\n")
    assert main(["simulate", "--config", str(f)]) == 2
    assert "filter.particles = 99999999999999999999" in one_error_line(capsys)
    f.write_text("[planner]\nhorizon = 1000000000\n")
    assert main(["simulate", "--config", str(f)]) == 2
    assert "planner.horizon = 1000000000" in one_error_line(capsys)


def test_toml_nested_5000_deep_is_one_line(tmp_path, capsys):
    f = tmp_path / "deep.toml"
    f.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_config(f)
    assert main(["simulate", "--config", str(f)]) == 2
    one_error_line(capsys)


# --- file inputs: regular files only, never blocking ----------------------------------------------


def _special(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind}.input"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev-zero":
        path.symlink_to("/dev/zero")
    elif kind == "directory":
        path.mkdir()
    return path


SPECIAL = ["fifo", "dev-zero", "directory"]


@pytest.mark.parametrize("kind", SPECIAL)
def test_a_special_file_is_refused_as_every_input(tmp_path, capsys, kind):
    path = _special(tmp_path, kind)
    for argv in (
        ["replay", str(path)],
        ["replay", str(path), "--summary-only"],
        ["identify", str(path)],
        ["simulate", "--config", str(path)],
        ["simulate", "--profile", str(path)],
    ):
        assert main(argv) == 2, argv
        line = one_error_line(capsys)
        assert str(path) in line, line
    assert stub_main.main(["--replay", str(path)]) == 2
    one_error_line(capsys, "sitl-stub")
    assert stub_main.main(["--config", str(path)]) == 2
    one_error_line(capsys, "sitl-stub")
    assert stub_main.main(["--signing-key", str(path)]) == 2
    one_error_line(capsys, "sitl-stub")


@pytest.mark.parametrize("kind", SPECIAL)
def test_a_special_run_json_is_no_setup_recorded_in_one_warning(tmp_path, capsys, kind):
    log = tmp_path / "flight"
    log.mkdir()
    shutil.copy(FIXTURES / "improved" / "offboard.tlog", log / "offboard.tlog")
    _special(tmp_path, kind).rename(log / "run.json")
    code = main(["replay", str(log / "offboard.tlog"), "--quiet", "--out", str(tmp_path / "o")])
    assert code in (0, 1)
    err = capsys.readouterr().err
    warnings = [ln for ln in err.splitlines() if "run.json" in ln]
    assert len(warnings) == 1 and "unusable" in warnings[0] and "no setup recorded" in warnings[0]
    assert "Traceback" not in err and "internal error" not in err


def test_a_tlog_too_big_to_replay_is_refused_before_it_is_read(tmp_path, capsys, default_limit):
    big = tmp_path / "big.tlog"
    with open(big, "wb") as fh:  # sparse: 40 GB of size, no disk
        fh.truncate(40 * 10**9)
    assert main(["replay", str(big)]) == 2
    line = one_error_line(capsys)
    assert "scanning" in line and "40 GB" in line and LIMIT_FLAG in line
    assert stub_main.main(["--replay", str(big)]) == 2
    assert "scanning" in one_error_line(capsys, "sitl-stub")
    with pytest.raises(resources.ResourceLimitError):
        resources.read_tlog_input(big)


def test_read_input_bytes_bounds_what_it_reads(tmp_path):
    f = tmp_path / "x"
    f.write_bytes(b"a" * 100)
    assert resources.read_input_bytes(f, "thing", 100) == b"a" * 100
    with pytest.raises(resources.InputFileError, match="larger than the 99 bytes"):
        resources.read_input_bytes(f, "thing", 99)
    with pytest.raises(resources.InputFileError, match="no such file"):
        resources.read_input_bytes(tmp_path / "missing", "thing")


# --- inputs that used to raise -------------------------------------------------------------------


def test_replay_of_a_fly_log_lost_before_offboard_is_one_line(tmp_path, capsys):
    data = (PRE_REFACTOR / "improved" / "offboard.tlog").read_bytes()
    walk = walk_records(data)
    log = tmp_path / "lost"
    log.mkdir()
    (log / "offboard.tlog").write_bytes(data[: walk.offsets[len(walk.offsets) // 3] - 8])
    shutil.copy(PRE_REFACTOR / "improved" / "run.json", log / "run.json")
    js = tmp_path / "r.json"
    argv = ["replay", str(log / "offboard.tlog"), "--out", str(tmp_path / "o"), "--json", str(js)]
    assert main(argv) == 2
    line = one_error_line(capsys)
    assert "answered no sample in OFFBOARD" in line
    assert "answered no sample in OFFBOARD" in json.loads(js.read_text())["error"]


RUN_JSON_CASES = {
    "source_system abc": ("source_system", "abc"),
    "source_system null": ("source_system", None),
    "seed -5": ("seed", -5),
    "2-D target": ("target_ned_m", [[1.0, 2.0], [3.0, 4.0]]),
    "NaN target": ("target_ned_m", [float("nan"), 0.0, 0.0]),
    "horizon 1e9": ("config", {"planner": {"horizon": 1000000000}}),
    "horizon 1e9 float": ("config", {"planner": {"horizon": 1e9}}),
}


@pytest.mark.parametrize("case", list(RUN_JSON_CASES))
def test_a_malformed_run_json_is_one_warning_and_the_banner(tmp_path, capsys, case, default_limit):
    key, value = RUN_JSON_CASES[case]
    log = tmp_path / "flight"
    log.mkdir()
    shutil.copy(FIXTURES / "improved" / "offboard.tlog", log / "offboard.tlog")
    run = json.loads((FIXTURES / "improved" / "run.json").read_text())
    run[key] = value
    (log / "run.json").write_text(json.dumps(run))
    js = tmp_path / "r.json"
    out = str(tmp_path / "o")
    code = main(["replay", str(log / "offboard.tlog"), "--quiet", "--out", out, "--json", str(js)])
    err = capsys.readouterr().err
    assert "Traceback" not in err and "internal error" not in err
    lines = [ln for ln in err.splitlines() if "run.json" in ln]
    assert len(lines) == 1 and "unusable" in lines[0] and key in lines[0], err
    report = json.loads(js.read_text())
    assert report["setup_from"] == "banner"  # seed 3 and the target from the banner
    assert report["seed"] == 3 and code == 0  # the flight's config is the default one


def test_sitl_stub_seed_minus_one_is_one_line(capsys):
    assert stub_main.main(["--seed", "-1"]) == 2
    assert "--seed" in one_error_line(capsys, "sitl-stub")


# --- the last resort -----------------------------------------------------------------------------


def test_an_unexpected_exception_is_one_line_exit_70(monkeypatch, capsys):
    import offboard.cli.simulate as cli_simulate

    def boom(args):
        raise RuntimeError("a bug\non two lines")

    monkeypatch.setattr(cli_simulate, "run", boom)
    monkeypatch.delenv("OFFBOARD_DEBUG", raising=False)
    assert main(["simulate"]) == 70
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("offboard: internal error: RuntimeError: a bug on two lines (please")
    assert "OFFBOARD_DEBUG=1" in err
    monkeypatch.setenv("OFFBOARD_DEBUG", "1")
    assert main(["simulate"]) == 70
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith("offboard: internal")


def test_sitl_stub_has_the_same_last_resort(monkeypatch, capsys):
    def boom(args):
        raise KeyError("bug")

    monkeypatch.setattr(stub_main, "options_from_args", boom)
    monkeypatch.delenv("OFFBOARD_DEBUG", raising=False)
    assert stub_main.main([]) == 70
    err = capsys.readouterr().err
    assert err.startswith("sitl-stub: internal error: KeyError:") and err.count("\n") == 1


def test_replay_of_a_built_log_still_works(tmp_path, capsys):
    """The bounded reader reads what it read before (a foreign log, no run.json)."""
    tlog = write_tlog(tmp_path / "v.tlog", flight_records(seconds=1.0))
    assert main(["replay", str(tlog), "--quiet", "--out", str(tmp_path / "o")]) == 0


def _position_only_log(samples: int) -> bytes:
    """The worst case for a replay's memory: nothing but the smallest LOCAL_POSITION_NED (all
    zero but the time, truncated to 4 payload bytes), each one a row."""
    import struct

    from test_replay_build import PX4, QUAD, T0_UNIX_US, packer

    d, mav = packer(2, 1, 1)
    hb = bytes(d.MAVLink_heartbeat_message(QUAD, PX4, 1, 0, 4, 3).pack(mav))
    out = []
    for k in range(samples):
        t_us = T0_UNIX_US + k * 10_000
        if k % 100 == 0:
            out.append(struct.pack(">Q", t_us) + hb)
        lpn = d.MAVLink_local_position_ned_message(1000 + 10 * k, 0, 0, 0, 0, 0, 0)
        out.append(struct.pack(">Q", t_us + 1) + bytes(lpn.pack(mav)))
    return b"".join(out)


@pytest.mark.parametrize("log", ["position-only", "fly-log"])
def test_the_replay_estimate_bounds_what_a_replay_allocates(tmp_path, log):
    if log == "fly-log":
        path = FIXTURES / "improved" / "offboard.tlog"
    else:
        path = tmp_path / "lpn.tlog"
        path.write_bytes(_position_only_log(3000))
    argv = ["replay", str(path), "--quiet", "--out", str(tmp_path / "o")]
    assert main(argv) == 0  # warm: kernels, imports
    tracemalloc.start()
    try:
        assert main(argv) == 0
        measured = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    from offboard.link import tlog_scan

    data = path.read_bytes()
    ix = tlog_scan.scan_bytes(data)
    samples = max(a.position_samples for a in tlog_scan.autopilots(ix))
    estimate = (
        resources.tlog_bytes(len(data))
        + resources.replay_rows_bytes(samples)
        + resources.controller_bytes(Config())
    )
    assert measured <= estimate <= 6 * measured, (measured, estimate)
