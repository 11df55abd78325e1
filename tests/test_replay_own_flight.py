"""Replay of our own lockstep flights against the stub: every recorded command is reproduced.

The flights are real subprocesses (``offboard demo``; ``offboard fly`` + ``sitl_stub`` with
signing) in lockstep, so they are deterministic however loaded the machine is; timeouts are
generous and nothing asserts on speed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as d2

from offboard.cli import main
from offboard.demo import free_udp_port
from offboard.link import convert, tlog_scan
from offboard.link.tlog import read_flight
from offboard.replay import decode_messages, flight_samples

pytestmark = pytest.mark.skipif(
    not (Path(__file__).resolve().parents[1] / "sitl_stub" / "__main__.py").exists(),
    reason="the stub vehicle (sitl_stub) is not in this checkout",
)

PY = sys.executable
ENV = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}
FLIGHT_TIMEOUT_S = 240.0


def _run(args: list[str], timeout: float = FLIGHT_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run(
        args, capture_output=True, text=True, timeout=timeout, env=ENV, stdin=subprocess.DEVNULL
    )


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory) -> Path:
    log = tmp_path_factory.mktemp("replay-demo") / "log"
    p = _run(
        [
            PY,
            "-m",
            "offboard",
            "demo",
            "--seed",
            "2",
            "--duration",
            "4",
            "--log",
            str(log),
            "--quiet",
        ]
    )
    assert p.returncode == 0, p.stderr[-3000:]
    return log


@pytest.fixture(scope="module")
def signed_log(tmp_path_factory) -> Path:
    log = tmp_path_factory.mktemp("replay-signed") / "log"
    port = free_udp_port()
    stub = subprocess.Popen(
        [
            PY,
            "-m",
            "sitl_stub",
            "--connect",
            f"udpout:127.0.0.1:{port}",
            "--lockstep",
            "--seed",
            "4",
            "--signing-passphrase",
            "pw",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        stdin=subprocess.DEVNULL,
        env=ENV,
    )
    try:
        assert stub.stderr is not None
        stub.stderr.readline()  # started
        p = _run(
            [
                PY,
                "-m",
                "offboard",
                "fly",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--signing-passphrase",
                "pw",
                "--duration",
                "2",
                "--seed",
                "9",
                "--target",
                "2,1,-3",
                "--log",
                str(log),
                "--connect-timeout",
                "30",
                "--quiet",
            ]
        )
        assert p.returncode == 0, p.stderr[-3000:]
    finally:
        stub.terminate()
        try:
            stub.wait(10)
        except subprocess.TimeoutExpired:
            stub.kill()
            stub.wait(5)
    return log


def replay_json(tmp_path: Path, tlog: Path, *extra: str) -> tuple[int, dict]:
    js = tmp_path / "r.json"
    code = main(
        ["replay", str(tlog), "--out", str(tmp_path / "out"), "--json", str(js), "--quiet", *extra]
    )
    return code, json.loads(js.read_text())


def test_replay_of_our_flight_reproduces_every_command(demo_log, tmp_path):
    run = json.loads((demo_log / "run.json").read_text())
    code, r = replay_json(tmp_path, demo_log / "offboard.tlog")
    assert code == 0, r["first_mismatch"]
    steps = run["summary"]["steps"]
    assert steps > 100
    assert r["commands_compared"] == steps and r["commands_matched"] == steps
    assert r["first_mismatch"] is None and r["own_log"] is True
    assert r["setup_from"] == "run.json" and r["seed"] == 2 and r["controller_steps"] == steps
    assert r["position_samples"] == r["rows_written"] == run["summary"]["telemetry_samples"]
    sys.stderr.write(
        f"\n[own flight: {r['commands_matched']} of {r['commands_compared']} commands matched]\n"
    )


def test_pairing_is_read_flights(demo_log):
    """The replay's own pairing (from the scanner's records) equals tlog.read_flight's."""
    tlog = demo_log / "offboard.tlog"
    ix = tlog_scan.scan_bytes(tlog.read_bytes())
    own = (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID)
    mine = flight_samples(decode_messages(ix, 1, own), 1, own).samples
    theirs = read_flight(tlog)
    assert len(mine) == len(theirs)
    for a, b in zip(mine, theirs, strict=True):
        assert a.obs.t_s == b.obs.t_s and a.controlled == b.controlled
        assert a.control_active == b.control_active
        np.testing.assert_array_equal(a.obs.pos_ned_m, b.obs.pos_ned_m)
        assert (a.recorded is None) == (b.recorded is None)
        if a.recorded is not None:
            assert a.recorded.thrust == b.recorded.thrust


def test_the_stubs_own_record_of_the_flight_replays_too(demo_log, tmp_path):
    code, r = replay_json(tmp_path, demo_log / "vehicle.tlog")
    assert code == 0, r["first_mismatch"]
    assert r["commands_compared"] > 100 and r["commands_matched"] == r["commands_compared"]
    assert r["setup_from"] == "run.json"  # matched to the flight by its banner


def test_another_seed_is_a_what_if_with_both_values(demo_log, tmp_path, capsys):
    """Another seed is a what-if (issue 16): exit 0, the first differing command still shown."""
    code, r = replay_json(tmp_path, demo_log / "offboard.tlog", "--seed", "3")
    assert code == 0 and r["what_if"] is True and r["what_if_changes"] == ["seed 2 -> 3"]
    fm = r["first_mismatch"]
    assert fm["index"] == 0 and r["commands_matched"] < r["commands_compared"]
    assert (
        set(fm["computed"])
        == set(fm["recorded"])
        == {"t_s", "thrust", "p_rad_s", "q_rad_s", "r_rad_s"}
    )
    assert fm["computed"] != fm["recorded"]
    err = capsys.readouterr().err
    assert "replaces the flight's seed 2" in err and "error" not in err


def test_one_altered_recorded_command_is_found_at_its_index(demo_log, tmp_path):
    """Change the thrust of the 10th controlled command in the log: mismatch at index 10."""
    src = demo_log / "offboard.tlog"
    ix = tlog_scan.scan_bytes(src.read_bytes())
    own = (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID)
    controlled = [
        s for s in flight_samples(decode_messages(ix, 1, own), 1, own).samples if s.controlled
    ]
    target_ms = convert.time_boot_ms(controlled[10].obs.t_s)
    mav_rx = d2.MAVLink(None)
    mav_tx = d2.MAVLink(None, srcSystem=own[0], srcComponent=own[1])
    out = bytearray()
    done = False
    for k in range(ix.count):
        pkt = ix.packet(k)
        if not done and ix.msgid[k] == tlog_scan.MSG_SET_ATTITUDE_TARGET and ix.sysid[k] == own[0]:
            m = mav_rx.decode(bytearray(pkt))
            if m.time_boot_ms == target_ms and m.type_mask == convert.TYPE_MASK_RATES:
                m.thrust = min(1.0, m.thrust + 0.125)
                pkt = bytes(m.pack(mav_tx))
                done = True
        out += int(ix.t_us[k]).to_bytes(8, "big") + pkt
    assert done
    altered = tmp_path / "offboard.tlog"
    altered.write_bytes(bytes(out))
    (tmp_path / "run.json").write_text((demo_log / "run.json").read_text())
    code, r = replay_json(tmp_path, altered)
    assert code == 1
    assert r["commands_matched"] == r["commands_compared"] - 1
    fm = r["first_mismatch"]
    assert fm["index"] == 10 and fm["t_s"] == controlled[10].obs.t_s
    assert fm["recorded"]["thrust"] != fm["computed"]["thrust"]


def test_signed_flight_replays_exactly(signed_log, tmp_path):
    tlog = signed_log / "offboard.tlog"
    ix = tlog_scan.scan_bytes(tlog.read_bytes())
    assert ix.signed.sum() > 100  # fly keeps the signatures in its log
    code, r = replay_json(tmp_path, tlog)
    assert code == 0, r["first_mismatch"]
    assert r["commands_compared"] > 50 and r["commands_matched"] == r["commands_compared"]
    assert r["seed"] == 9 and r["target_ned_m"] == [2.0, 1.0, -3.0]
    assert r["scan"]["signed"] > 100


def test_without_run_json_the_banner_gives_seed_and_target(demo_log, tmp_path):
    lone = tmp_path / "lone" / "flight.tlog"
    lone.parent.mkdir()
    lone.write_bytes((demo_log / "offboard.tlog").read_bytes())
    code, r = replay_json(tmp_path, lone)
    assert r["setup_from"] == "banner" and r["seed"] == 2
    assert r["target_ned_m"] == [20.0, 0.0, -5.0]
    # the demo flies the default configuration, so the commands still match
    assert code == 0 and r["commands_matched"] == r["commands_compared"] > 100
    assert any("banner" in w for w in r["warnings"])


def test_replay_with_another_controller_says_so_and_differs(demo_log, tmp_path, capsys):
    code, r = replay_json(tmp_path, demo_log / "offboard.tlog", "--controller", "pid")
    assert code == 0 and r["controller"] == "pid" and r["what_if"] is True
    assert r["commands_matched"] < r["commands_compared"]
    assert "--controller pid replaces the flight's improved" in capsys.readouterr().err


def test_a_pid_demo_flight_replays_exactly(tmp_path):
    log = tmp_path / "log"
    p = _run(
        [
            PY,
            "-m",
            "offboard",
            "demo",
            "--controller",
            "pid",
            "--seed",
            "1",
            "--duration",
            "3",
            "--log",
            str(log),
            "--quiet",
        ]
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert json.loads((log / "run.json").read_text())["config"]["controller"] == "pid"
    code, r = replay_json(tmp_path, log / "offboard.tlog")
    assert code == 0, r["first_mismatch"]
    assert r["controller"] == "pid" and r["commands_compared"] > 50
    assert r["commands_matched"] == r["commands_compared"]
