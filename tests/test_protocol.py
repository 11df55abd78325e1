"""offboard.protocol: mode encodings, CRC, framing lengths, tlog round trip and resync, and that
no package import sets MAVLINK20 while a Connection still speaks MAVLink 2."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from offboard.protocol import framing, ids, modes, signing, type_mask
from offboard.protocol import tlog as tlog_format
from offboard.protocol.dialect import mavlink
from offboard.protocol.modes import CopterMode, Px4Main, Px4Sub


def _packer(sign: bool = False) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    if sign:
        mav.signing.secret_key = signing.key_from_passphrase("k")
        mav.signing.sign_outgoing = True
    return mav


def _lpn(i: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_local_position_ned_message(i, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)


# --- modes -----------------------------------------------------------------------------------


def test_px4_modes_encode_and_decode_known_values():
    assert modes.px4_custom_mode(Px4Main.OFFBOARD) == 6 << 16 == 393216
    assert modes.px4_custom_mode(Px4Main.AUTO, Px4Sub.LOITER) == 4 << 16 | 3 << 24 == 50593792
    assert modes.px4_mode(50593792) == (4, 3)
    assert modes.px4_mode(393216) == (6, 0)
    assert modes.px4_mode_name(*modes.px4_mode(50593792)) == "AUTO.LOITER"
    assert modes.px4_mode_name(6, 0) == "OFFBOARD"
    assert modes.px4_mode_name(4, 0) == "AUTO.0" and modes.px4_mode_name(42, 0) == "MODE42"
    for main in Px4Main:
        for sub in Px4Sub:
            assert modes.px4_mode(modes.px4_custom_mode(main, sub)) == (main, sub)


def test_copter_modes_are_arducopters_numbers():
    expected = {
        "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
        "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "AUTOTUNE": 15, "POSHOLD": 16,
        "BRAKE": 17, "THROW": 18, "GUIDED_NOGPS": 20, "SMART_RTL": 21,
    }  # fmt: skip
    assert {m.name: int(m) for m in CopterMode} == expected
    assert modes.copter_mode_name(20) == "GUIDED_NOGPS" and modes.copter_mode_name(8) == "MODE8"
    assert modes.GUID_OPTIONS_REAL_THRUST == 8


def test_type_masks_and_ids_are_the_known_numbers():
    assert type_mask.RATES_THRUST == 128 and type_mask.ATTITUDE_THRUST == 7
    assert type_mask.IGNORE_THRUST == 64 and type_mask.IGNORE_RATES == (1, 2, 4)
    assert (ids.MSG_HEARTBEAT, ids.MSG_LOCAL_POSITION_NED, ids.MSG_COMMAND_ACK) == (0, 32, 77)
    assert (ids.MSG_SET_ATTITUDE_TARGET, ids.MSG_ATTITUDE_TARGET) == (82, 83)
    assert (ids.CMD_DO_SET_MODE, ids.CMD_COMPONENT_ARM_DISARM) == (176, 400)
    assert ids.is_autopilot(1, 1, ids.AUTOPILOT_PX4, ids.TYPE_QUADROTOR)
    assert not ids.is_autopilot(1, 1, ids.AUTOPILOT_INVALID, ids.TYPE_QUADROTOR)
    assert not ids.is_autopilot(1, 1, ids.AUTOPILOT_PX4, ids.TYPE_ONBOARD_CONTROLLER)
    assert not ids.is_autopilot(0, 1, ids.AUTOPILOT_PX4, ids.TYPE_QUADROTOR)
    assert not ids.is_autopilot(1, 191, ids.AUTOPILOT_PX4, ids.TYPE_QUADROTOR)


# --- framing and CRC -------------------------------------------------------------------------


@pytest.mark.parametrize("sign", [False, True])
@pytest.mark.parametrize("v1", [False, True])
def test_crc_and_length_of_pymavlink_packets(v1, sign):
    if v1 and sign:
        pytest.skip("MAVLink 1 has no signing")
    msg = _lpn(7)
    pkt = bytes(msg.pack(_packer(sign), force_mavlink1=v1))
    assert framing.packet_length(pkt) == len(pkt)
    assert framing.packet_length(b"\x00" + pkt, 1) == len(pkt)
    sig = 13 if sign else 0
    payload = pkt[1]  # MAVLink 2 drops trailing zero bytes of the payload
    assert len(pkt) == (8 + payload if v1 else 12 + payload + sig)
    assert payload == 28 or not v1  # LOCAL_POSITION_NED
    end = len(pkt) - sig - 2
    crc = framing.frame_crc(pkt[:end], msg.crc_extra)
    assert crc == msg._crc == int.from_bytes(pkt[end : end + 2], "little")
    assert framing.packet_crc_ok(pkt)
    assert framing.header(pkt)[1:4] == (ids.MSG_LOCAL_POSITION_NED, 1, 1)
    assert framing.is_signed(pkt) == sign


def test_framing_lengths_from_headers_alone():
    assert framing.packet_length(bytes([0xFE, 9])) == 8 + 9
    assert framing.packet_length(bytes([0xFD, 9, 0])) == 12 + 9
    assert framing.packet_length(bytes([0xFD, 9, 1])) == 12 + 9 + 13
    assert framing.packet_length(bytes([0xFD, 9])) is None  # flags cut off
    assert framing.packet_length(bytes([0xFE])) is None
    assert framing.packet_length(b"\x00\x01\x02") is None


def test_bad_crc_detected_scalar_and_vectorized():
    good = bytes(_lpn(1).pack(_packer()))
    bad = bytearray(good)
    bad[12] ^= 0xFF
    signed = bytes(_lpn(2).pack(_packer(sign=True)))
    v1 = bytes(_lpn(3).pack(_packer(), force_mavlink1=True))
    packets = [good, bytes(bad), signed, v1]
    assert [framing.packet_crc_ok(p) for p in packets] == [True, False, True, True]
    data = b"".join(packets)
    arr = np.frombuffer(data, dtype=np.uint8)
    lens = np.array([len(p) for p in packets], dtype=np.int64)
    off = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
    hdr = [framing.header(p) for p in packets]
    ok = framing.crc_ok_all(
        arr,
        off,
        lens,
        np.array([framing.is_signed(p) for p in packets]),
        np.array([h.msg_id for h in hdr], dtype=np.int64),
    )
    assert ok.tolist() == [True, False, True, True]


def test_strip_signature_gives_the_unsigned_packet():
    signed = bytes(_lpn(5).pack(_packer(sign=True)))
    plain = framing.strip_signature(signed)
    assert len(plain) == len(signed) - 13 and not framing.is_signed(plain)
    assert framing.packet_crc_ok(plain)
    assert mavlink.MAVLink(None).decode(bytearray(plain)).time_boot_ms == 5
    assert framing.strip_signature(plain) == plain


def test_split_datagram_marks_garbage_and_truncation():
    a, b = bytes(_lpn(1).pack(_packer())), bytes(_lpn(2).pack(_packer()))
    pieces = framing.split_datagram(b"xy" + a + b[:-3])
    assert [(p.reason, len(p.data)) for p in pieces] == [
        ("garbage", 2),
        (None, len(a)),
        ("truncated", len(b) - 3),
    ]


# --- tlog ------------------------------------------------------------------------------------


def test_tlog_writer_reader_round_trip(tmp_path):
    tx = _packer()
    packets = [bytes(_lpn(i).pack(tx, force_mavlink1=i == 1)) for i in range(4)]
    path = tmp_path / "x.tlog"
    with tlog_format.TlogWriter(path) as w:
        for i, p in enumerate(packets):
            w.write(p, 1.7e9 + i * 0.01)
        w.write(b"", 1.7e9)  # empty: not a record
    got = list(tlog_format.read_records(path))
    assert [r.packet for r in got] == packets
    assert [r.t_us for r in got] == [int((1.7e9 + i * 0.01) * 1e6) for i in range(4)]
    assert got[2].t_s == pytest.approx(1.7e9 + 0.02)


def test_nondecreasing_writer_never_goes_back(tmp_path):
    path = tmp_path / "v.tlog"
    w = tlog_format.TlogWriter(path, flush_s=None, nondecreasing=True)
    pkt = bytes(_lpn(0).pack(_packer()))
    for t in (100, 50, 200):
        w.write_us(t, pkt)
    w.close()
    assert [r.t_us for r in tlog_format.read_records(path)] == [100, 100, 200]


def test_reader_resynchronizes_over_garbage():
    tx = _packer(sign=True)
    t0 = 1_700_000_000_000_000
    recs = [
        tlog_format.STAMP.pack(t0 + i) + bytes(_lpn(i).pack(tx, force_mavlink1=False))
        for i in range(4)
    ]
    garbage = b"\xfd\x05\x00garbage\xfe\x01"  # start bytes inside garbage
    data = recs[0] + garbage + recs[1] + recs[2] + recs[3][:-5]
    walk = tlog_format.walk_records(data)
    got = list(tlog_format.iter_records(data, walk))
    assert [r.t_us - t0 for r in got] == [0, 1, 2]
    assert walk.garbage_bytes == len(garbage) and walk.garbage_runs == 1
    assert walk.truncated_bytes == len(recs[3]) - 5
    assert all(framing.packet_crc_ok(r.packet) for r in got)


def test_choose_autopilot_rule():
    a = tlog_format.AutopilotInfo(3, ids.AUTOPILOT_PX4, 2, 0, 0)
    b = tlog_format.AutopilotInfo(5, ids.AUTOPILOT_PX4, 2, 10, 4)
    assert tlog_format.choose_autopilot([a, b]) is b  # the first that sends positions
    assert tlog_format.choose_autopilot([a]) is a  # else the first
    assert tlog_format.choose_autopilot([]) is None
    assert tlog_format.choose_autopilot([a, b], 3) is a
    assert tlog_format.choose_autopilot([a, b], 9) is None


# --- MAVLINK20 -------------------------------------------------------------------------------

_NO_ENV_SCRIPT = textwrap.dedent(
    """
    import os, socket
    import offboard.link, offboard.link.connection, offboard.link.session, offboard.replay
    import sitl_stub, sitl_stub.server, sitl_stub.replay
    from offboard.link import convert
    from offboard.link.connection import Connection
    assert "MAVLINK20" not in os.environ, "set by an import"
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(5)
    conn = Connection(f"udpout:127.0.0.1:{peer.getsockname()[1]}")
    conn.send(convert.heartbeat())
    data, addr = peer.recvfrom(512)
    assert data[0] == 0xFD, data[:1]
    from offboard.protocol.dialect import mavlink
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    peer.sendto(bytes(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(tx)), addr)
    got = None
    for _ in range(200):
        got = conn.receive()
        if got is not None:
            break
        conn.wait(0.02)
    assert got is not None and got.get_type() == "HEARTBEAT"
    conn.send(convert.heartbeat())
    assert peer.recvfrom(512)[0][0] == 0xFD
    assert "MAVLINK20" not in os.environ, "set by the connection"
    conn.close()
    print("ok")
    """
)


def test_packages_leave_mavlink20_unset_and_connections_speak_mavlink2():
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    out = subprocess.run(
        [sys.executable, "-c", _NO_ENV_SCRIPT],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_crc_tables_look_up_every_dialect_id_and_refuse_the_rest():
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    t = framing.crc_tables()
    ids = np.array(sorted(mavlink.mavlink_map), dtype=np.int64)
    known, extra = t.lookup(ids)
    assert known.all()
    assert extra.tolist() == [mavlink.mavlink_map[int(i)].crc_extra for i in ids]
    unknown = np.array([1, 2**24 - 1, int(ids.max()) + 1, 12000], dtype=np.int64)
    unknown = unknown[~np.isin(unknown, ids)]
    known, extra = t.lookup(unknown)
    assert not known.any() and not extra.any()
    assert t.ids.nbytes + t.extras.nbytes < 2**16  # not a table of all 2**24 ids
