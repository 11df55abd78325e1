"""What-if replay (issue 16 item 2): a replay whose setup differs from the recorded one reports
how far the commands and the predicted path differ, exits 0 and says no mismatch; one with the
recorded setup is judged bit for bit as before.

Uses the recorded demo flights of tests/fixtures/generic_target (seed 3, 6 s, 599 commands,
recorded with this version's numerics; tests/fixtures/pre_refactor holds the old ones).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from offboard.cli import main
from offboard.config import Config, config_from_record, load_config, with_overrides
from offboard.replay_compare import (
    CHANNELS,
    RecordedSetup,
    command_deviation,
    config_changes,
    setup_changes,
)

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "generic_target"
TLOG = FIXTURES / "improved" / "offboard.tlog"


def replay(tmp_path: Path, *extra: str, tlog: Path = TLOG) -> tuple[int, dict]:
    js = tmp_path / "r.json"
    code = main(["replay", str(tlog), "--out", str(tmp_path / "out"), "--json", str(js), *extra])
    return code, json.loads(js.read_text())


def test_the_recorded_setup_is_an_exact_replay(tmp_path, capsys):
    code, r = replay(tmp_path, "--quiet")
    assert code == 0 and r["what_if"] is False and r["what_if_changes"] == []
    assert r["commands_matched"] == r["commands_compared"] == 599
    assert all(d == {"max": 0.0, "rms": 0.0} for d in r["command_deviation"].values())
    assert r["predicted_paths"] is None


@pytest.mark.parametrize(
    "flags",
    [
        ["--particles", "20"],  # the flight's own count
        ["--seed", "3"],  # the flight's own seed
        ["--controller", "improved"],
        ["--config", str(FIXTURES / "improved" / "config.toml")],  # the flight's own file
        ["--target", "20,0,-5"],
    ],
)
def test_flags_that_restate_the_recorded_setup_keep_it_exact(flags, tmp_path):
    code, r = replay(tmp_path, "--quiet", *flags)
    assert code == 0 and r["what_if"] is False
    assert r["commands_matched"] == r["commands_compared"] == 599


@pytest.mark.parametrize(
    "flags, change",
    [
        (["--controller", "pid"], "controller 'improved' -> 'pid'"),
        (["--seed", "5"], "seed 3 -> 5"),
        (["--particles", "40"], "filter.particles 20 -> 40"),
    ],
)
def test_another_setup_is_a_what_if_with_figures(flags, change, tmp_path, capsys):
    code, r = replay(tmp_path, *flags)
    out, err = capsys.readouterr()
    assert code == 0, err
    assert r["what_if"] is True and change in r["what_if_changes"]
    # the existing keys stay, with what they always meant
    assert r["commands_compared"] == 599 and r["commands_matched"] < 599
    assert r["first_mismatch"] is not None
    dev = r["command_deviation"]
    assert set(dev) == set(CHANNELS)
    assert dev["thrust"]["max"] > 0
    for d in dev.values():
        assert 0 <= d["rms"] <= d["max"]
    # the largest thrust and rate deviation agree with the existing max_deviation
    assert dev["thrust"]["max"] == pytest.approx(r["max_deviation"]["thrust"], rel=1e-6)
    rates = max(dev[c]["max"] for c in ("p_rad_s", "q_rad_s", "r_rad_s"))
    assert rates == pytest.approx(r["max_deviation"]["rates_rad_s"], rel=1e-6)
    paths = r["predicted_paths"]
    assert paths["duration_s"] == pytest.approx(5.98, abs=0.05)  # the controlled span
    assert paths["path_difference_m"]["max"] >= paths["path_difference_m"]["rms"] > 0
    assert len(paths["what_if_path_ned_m"]) == pytest.approx(60, abs=2)  # every 0.1 s
    assert "MISMATCH" not in out and "error" not in err
    assert "what-if replay" in out and "predicted on the model" in out


def test_no_predict_skips_the_paths(tmp_path):
    code, r = replay(tmp_path, "--quiet", "--controller", "pid", "--no-predict")
    assert code == 0 and r["what_if"] is True and r["predicted_paths"] is None
    assert r["command_deviation"]["thrust"]["max"] > 0


def test_the_pid_flight_replayed_with_improved_is_a_what_if(tmp_path):
    code, r = replay(tmp_path, "--quiet", "--controller", "improved",
                     tlog=FIXTURES / "pid" / "offboard.tlog")  # fmt: skip
    assert code == 0 and r["what_if_changes"][0] == "controller 'pid' -> 'improved'"


def test_command_deviation_is_max_and_rms_per_channel():
    computed = np.array([[0.5, 0.1, 0.0, 0.0], [0.7, -0.1, 0.2, 0.0], [np.nan, 0, 0, 0]])
    recorded = np.array([[0.4, 0.1, 0.0, 0.0], [0.4, 0.1, 0.0, 0.0], [0.4, 0, 0, 0]])
    dev = command_deviation(computed, recorded)
    assert dev["thrust"].max == pytest.approx(0.3)
    assert dev["thrust"].rms == pytest.approx(np.sqrt((0.1**2 + 0.3**2) / 2))
    assert dev["p_rad_s"].max == pytest.approx(0.2) and dev["r_rad_s"].max == 0.0
    empty = command_deviation(np.empty((0, 4)), np.empty((0, 4)))
    assert all(d.max == 0.0 and d.rms == 0.0 for d in empty.values())


def test_setup_changes_name_each_difference():
    cfg = Config()
    rec = RecordedSetup(cfg, 2, (20.0, 0.0, -5.0), "run.json")
    assert setup_changes(rec, cfg, 2, (20.0, 0.0, -5.0)) == []
    other = with_overrides(cfg, **{"planner.horizon": 30, "controller": "pid"})
    assert setup_changes(rec, other, 4, (1.0, 0.0, -5.0)) == [
        "controller 'improved' -> 'pid'",
        "planner.horizon 40 -> 30",
        "seed 2 -> 4",
        "target_ned_m [20.0, 0.0, -5.0] -> [1.0, 0.0, -5.0]",
    ]
    # a banner records seed and target only; no record at all: nothing to differ from
    banner = RecordedSetup(None, 2, (20.0, 0.0, -5.0), "banner")
    assert setup_changes(banner, other, 2, (20.0, 0.0, -5.0)) == []
    assert setup_changes(RecordedSetup(None, None, None, "none"), other, 9, (0, 0, 0)) == []
    # the fixture's file is the defaults of the offboard it flew with (0.1.0), not of today's
    flown = load_config(FIXTURES.parent / "pre_refactor" / "improved" / "config.toml")
    assert config_changes(config_from_record({}, "0.1.0"), flown) == []
    assert config_changes(cfg, flown) == ["improved.rollout_trig 'poly' -> 'libm'"]


def test_a_changed_recorded_command_with_the_recorded_setup_is_still_a_mismatch(tmp_path, capsys):
    """Exactness is judged when the setup matches: one altered command in the log, exit 1."""
    from pymavlink.dialects.v20 import ardupilotmega as d2

    from offboard.link import convert, tlog_scan
    from offboard.replay import decode_messages, flight_samples

    ix = tlog_scan.scan_bytes(TLOG.read_bytes())
    own = (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID)
    samples = flight_samples(decode_messages(ix, 1, own), 1, own).samples
    target_ms = convert.time_boot_ms([s for s in samples if s.controlled][50].obs.t_s)
    rx, tx = d2.MAVLink(None), d2.MAVLink(None, srcSystem=own[0], srcComponent=own[1])
    out, done = bytearray(), False
    for k in range(ix.count):
        pkt = ix.packet(k)
        if not done and ix.msgid[k] == tlog_scan.MSG_SET_ATTITUDE_TARGET and ix.sysid[k] == own[0]:
            m = rx.decode(bytearray(pkt))
            if m.time_boot_ms == target_ms and m.type_mask == convert.TYPE_MASK_RATES:
                m.thrust = min(1.0, m.thrust + 0.125)
                pkt, done = bytes(m.pack(tx)), True
        out += int(ix.t_us[k]).to_bytes(8, "big") + pkt
    assert done
    altered = tmp_path / "flight" / "offboard.tlog"
    altered.parent.mkdir()
    altered.write_bytes(bytes(out))
    (altered.parent / "run.json").write_text((TLOG.parent / "run.json").read_text())
    code, r = replay(tmp_path, "--quiet", tlog=altered)
    assert code == 1 and r["what_if"] is False
    assert r["commands_matched"] == r["commands_compared"] - 1
    assert r["first_mismatch"]["index"] == 50
    assert r["command_deviation"]["thrust"]["max"] == pytest.approx(0.125, abs=1e-6)
    assert "differs" in capsys.readouterr().err
