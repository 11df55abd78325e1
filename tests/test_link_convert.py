"""convert, telemetry assembly, tlog writing/reading and the connection URL/key helpers."""

from __future__ import annotations

import hashlib
import math
import os

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.interfaces import Command
from offboard.link import convert
from offboard.link.connection import LinkError, normalize_url, signing_key
from offboard.link.telemetry import TelemetryAssembler
from offboard.link.tlog import ScanStats, TlogWriter, iter_messages, iter_records

MAX_RATE = (3.84, 3.84, 3.49)


def wire(msg, sysid=1, compid=1, v1=False):
    tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mavlink.MAVLink(None).parse_buffer(msg.pack(tx, force_mavlink1=v1))[0]


OFFBOARD = convert.px4_custom_mode(6)


def heartbeat(
    custom_mode=OFFBOARD, base_mode=129, sysid=1, compid=1, autopilot=mavlink.MAV_AUTOPILOT_PX4
):
    return wire(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, base_mode, custom_mode, 4, 3
        ),
        sysid,
        compid,
    )


def lpn(t_ms, x=1.0, y=2.0, z=-3.0, sysid=1):
    return wire(mavlink.MAVLink_local_position_ned_message(t_ms, x, y, z, 0.1, 0.2, 0.3), sysid)


def attitude(t_ms, roll=0.1, pitch=-0.2, yaw=1.5):
    return wire(mavlink.MAVLink_attitude_message(t_ms, roll, pitch, yaw, 0.01, 0.02, 0.03))


# --- modes -------------------------------------------------------------------------------------


def test_px4_mode_encoding():
    assert convert.px4_custom_mode(6) == 393216
    assert convert.px4_mode(convert.px4_custom_mode(4, 3)) == (4, 3)
    assert convert.mode_name(convert.PX4, convert.px4_custom_mode(4, 3)) == "AUTO.LOITER"
    assert convert.is_offboard_mode(convert.PX4, 393216)
    assert not convert.is_offboard_mode(convert.PX4, convert.px4_custom_mode(3))
    assert convert.is_offboard_mode(convert.ARDUPILOT, 20)
    assert convert.mode_name(convert.ARDUPILOT, 20) == "GUIDED_NOGPS"
    assert convert.offboard_mode_params(convert.PX4) == (1.0, 6.0, 0.0)
    assert convert.offboard_mode_params(convert.ARDUPILOT) == (1.0, 20.0, 0.0)
    assert convert.hold_mode_params(convert.PX4, land=False) == (1.0, 4.0, 3.0)
    assert convert.hold_mode_params(convert.PX4, land=True) == (1.0, 4.0, 6.0)
    assert convert.autopilot_kind(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA) == convert.ARDUPILOT


# --- telemetry -> observation -------------------------------------------------------------------


def test_observation_fields_and_units():
    obs = convert.observation(lpn(12345), attitude(12340))
    assert obs.t_s == pytest.approx(12.345)
    np.testing.assert_allclose(obs.pos_ned_m, [1.0, 2.0, -3.0])
    np.testing.assert_allclose(obs.vel_ned_m_s, [0.1, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(obs.euler_rad, [0.1, -0.2, 1.5], rtol=1e-6)
    np.testing.assert_allclose(obs.rates_frd_rad_s, [0.01, 0.02, 0.03], rtol=1e-6)


def test_old_or_nonfinite_attitude_is_dropped():
    assert convert.observation(lpn(5000), attitude(4000)).euler_rad is None
    bad = convert.observation(lpn(5000), attitude(5000, roll=float("nan")))
    assert bad.euler_rad is None and bad.rates_frd_rad_s is not None


def test_assembler_is_a_function_of_the_sequence():
    seq = [
        lpn(100),
        heartbeat(sysid=1),
        attitude(110),
        lpn(110),
        lpn(110),
        lpn(105),
        lpn(120, sysid=2),
        attitude(120),
        lpn(120),
    ]

    def run():
        a = TelemetryAssembler()
        return a, [o for o in (a.feed(m) for m in seq) if o is not None]

    a, obs = run()
    _, again = run()
    assert [o.t_s for o in obs] == [0.11, 0.12]  # before the heartbeat, duplicates, other sysid
    assert [o.t_s for o in again] == [o.t_s for o in obs]
    assert a.skipped_samples == 2
    assert a.control_active and a.vehicle.mode == "OFFBOARD"


def test_assembler_ignores_non_autopilot_heartbeats_and_follows_mode():
    a = TelemetryAssembler()
    a.feed(heartbeat(compid=190))
    a.feed(heartbeat(sysid=255, compid=1, autopilot=mavlink.MAV_AUTOPILOT_INVALID))
    assert a.vehicle is None
    a.feed(heartbeat(custom_mode=convert.px4_custom_mode(3), base_mode=1))
    assert a.vehicle.system_id == 1 and not a.control_active and not a.vehicle.armed
    a.feed(heartbeat())
    assert a.control_active


# --- commands -----------------------------------------------------------------------------------


def test_clamp_and_finalize():
    hover = Command(0.0, 0.5, np.zeros(3))
    c, bad = convert.finalize_command(
        Command(1.0, 1.7, np.array([9.0, -9.0, 1.0])), hover, MAX_RATE, 1.0
    )
    assert not bad and c.thrust == 1.0
    np.testing.assert_allclose(c.rates_frd_rad_s, [3.84, -3.84, 1.0])
    c, bad = convert.finalize_command(Command(1.0, -0.2, np.zeros(3)), hover, MAX_RATE, 1.0)
    assert c.thrust == 0.0
    for nonfinite in (
        Command(2.0, float("nan"), np.zeros(3)),
        Command(2.0, 0.4, np.array([0.0, float("inf"), 0.0])),
    ):
        c, bad = convert.finalize_command(nonfinite, hover, MAX_RATE, 2.0)
        assert bad and c.thrust == 0.5 and c.t_s == 2.0
        np.testing.assert_array_equal(c.rates_frd_rad_s, np.zeros(3))


@given(
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3),
)
def test_finalized_commands_are_always_sendable(thrust, rates):
    hover = Command(0.0, 0.5, np.zeros(3))
    c, _ = convert.finalize_command(Command(0.0, thrust, np.array(rates)), hover, MAX_RATE, 0.5)
    assert c.is_finite() and 0.0 <= c.thrust <= 1.0
    assert np.all(np.abs(c.rates_frd_rad_s) <= np.asarray(MAX_RATE))


def test_set_attitude_target_round_trip():
    cmd = Command(12.34, 0.61, np.array([0.1, -0.2, 0.3]))
    msg = wire(convert.set_attitude_target(cmd, 1, 1), sysid=245, compid=191)
    assert msg.type_mask == 128 and list(msg.q) == [1.0, 0.0, 0.0, 0.0]
    assert msg.time_boot_ms == 12340 and (msg.target_system, msg.target_component) == (1, 1)
    back = convert.command_from_attitude_target(msg)
    ref = convert.as_sent(cmd)
    assert back.t_s == ref.t_s and back.thrust == ref.thrust
    np.testing.assert_array_equal(back.rates_frd_rad_s, ref.rates_frd_rad_s)


def test_level_attitude_target():
    msg = wire(convert.level_attitude_target(1.0, math.pi / 2, 0.55, 1, 1))
    assert msg.type_mask == 7
    np.testing.assert_allclose(
        msg.q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], rtol=1e-6
    )
    assert convert.command_from_attitude_target(msg) is None


# --- tlog --------------------------------------------------------------------------------------


def test_tlog_written_is_read_by_pymavlink_and_by_us(tmp_path):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    path = tmp_path / "x.tlog"
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [
        mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3),
        mavlink.MAVLink_local_position_ned_message(10, 1, 2, 3, 0, 0, 0),
        convert.set_attitude_target(Command(0.01, 0.5, np.zeros(3)), 1, 1),
    ]
    with TlogWriter(path) as w:
        for i, m in enumerate(msgs):
            w.write(m.pack(tx, force_mavlink1=(i == 1)), 1.7e9 + i)
    conn = mavutil.mavlink_connection(str(path))
    got = []
    while (m := conn.recv_msg()) is not None:
        got.append((m.get_type(), m._timestamp))
    assert got == [
        ("HEARTBEAT", 1.7e9),
        ("LOCAL_POSITION_NED", 1.7e9 + 1),
        ("SET_ATTITUDE_TARGET", 1.7e9 + 2),
    ]
    ours = [(m.get_type(), t) for t, m in iter_messages(path)]
    assert ours == got


def test_tlog_reader_skips_garbage_and_truncation(tmp_path):
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    key = hashlib.sha256(b"k").digest()
    tx.signing.secret_key = key
    tx.signing.sign_outgoing = True
    rec = []
    for i in range(3):
        pkt = mavlink.MAVLink_local_position_ned_message(i, 0, 0, 0, 0, 0, 0).pack(tx)
        rec.append((1_700_000_000_000_000 + i).to_bytes(8, "big") + pkt)
    data = rec[0] + b"\x00garbage\xff" + rec[1] + rec[2][:-5]
    stats = ScanStats()
    records = list(iter_records(data, stats))
    assert [r.t_us % 10 for r in records] == [0, 1]
    assert stats.truncated and stats.garbage_bytes > 0
    path = tmp_path / "g.tlog"
    path.write_bytes(data)
    assert [m.time_boot_ms for _, m in iter_messages(path)] == [0, 1]


# --- connection helpers --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:0.0.0.0:14540", "udpin:0.0.0.0:14540"),
        ("udpin://0.0.0.0:14540", "udpin:0.0.0.0:14540"),
        ("udp://:14540", "udpin:0.0.0.0:14540"),
        ("udp://127.0.0.1:14541", "udpin:127.0.0.1:14541"),
        ("udpout://127.0.0.1:14580", "udpout:127.0.0.1:14580"),
        ("udpout:127.0.0.1:14580", "udpout:127.0.0.1:14580"),
        ("tcp://127.0.0.1:5760", "tcp:127.0.0.1:5760"),
        ("tcp:localhost:5760", "tcp:localhost:5760"),
        ("serial:///dev/ttyUSB0:57600", "/dev/ttyUSB0,57600"),
        ("/dev/ttyACM0", "/dev/ttyACM0"),
        ("/dev/ttyUSB0,921600", "/dev/ttyUSB0,921600"),
    ],
)
def test_urls(url, expected):
    assert normalize_url(url) == expected


@pytest.mark.parametrize("url", ["", "http://x", "udpin:0.0.0.0:99999", "udp://:port", "nonsense"])
def test_bad_urls(url):
    with pytest.raises(LinkError):
        normalize_url(url)


def test_signing_keys(tmp_path):
    assert signing_key(None, "secret") == hashlib.sha256(b"secret").digest()
    f = tmp_path / "k.bin"
    f.write_bytes(bytes(range(32)))
    assert signing_key(str(f), None) == bytes(range(32))
    f.write_bytes(b"short")
    with pytest.raises(LinkError, match="32 raw bytes"):
        signing_key(str(f), None)
    with pytest.raises(LinkError, match="cannot read"):
        signing_key(str(tmp_path / "missing"), None)
    with pytest.raises(LinkError, match="not both"):
        signing_key(str(f), "x")
    assert signing_key(None, None) is None


_SPECIAL = [0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 1.2, -1.2, 3.5, -3.5, 5.0, 1e-300, math.inf, -math.inf]


@given(
    st.lists(
        st.one_of(st.sampled_from([*_SPECIAL, math.nan]), st.floats()), min_size=3, max_size=3
    ),
    st.one_of(st.sampled_from([*_SPECIAL, math.nan, 0.3, -0.2, 1.5]), st.floats()),
    st.sampled_from([(1.0, 1.0, 0.5), (3.5, 3.5, 1.2)]),
)
def test_finalize_command_is_the_numpy_clamp_bit_for_bit(
    rates: list[float], thrust: float, lim: tuple[float, float, float]
) -> None:
    """finalize_command on Python floats equals what it was in numpy: the non-finite command
    replaced by the hover, then clamp_command (np.clip), values and signed zeros alike."""
    from offboard.link.convert import clamp_command, finalize_command

    hover = Command(0.0, 0.45, np.array([0.0, -0.0, 0.0]))
    cmd = Command(1.0, thrust, np.array(rates))
    got, bad = finalize_command(cmd, hover, lim, 2.0)
    want_bad = not cmd.is_finite()
    chosen = Command(2.0, hover.thrust, hover.rates_frd_rad_s) if want_bad else Command(
        2.0, float(thrust), np.array(rates)
    )  # fmt: skip
    want = clamp_command(chosen, lim)
    assert bad == want_bad and got.t_s == 2.0
    assert np.float64(got.thrust).view(np.int64) == np.float64(want.thrust).view(np.int64)
    assert np.array_equal(got.rates_frd_rad_s.view(np.int64), want.rates_frd_rad_s.view(np.int64))
