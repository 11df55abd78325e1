"""The fast tlog scanner: record splitting, CRCs, resynchronization, summaries (pure, no files)."""

from __future__ import annotations

import random
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from test_replay_build import (
    ARDUPILOT,
    KEY,
    flight_records,
    gcs_records,
    merge,
    packer,
    tlog_bytes,
)

from offboard.link import tlog_scan as ts


def _conserved(ix: ts.TlogIndex) -> None:
    """Every byte is a record, garbage or the truncated tail."""
    assert 8 * ix.count + int(ix.length.sum()) + ix.garbage_bytes + ix.truncated_bytes == len(
        ix.data
    )


def test_v1_v2_and_signed_records_are_indexed_with_their_headers():
    recs = merge(
        flight_records(2.0, version=1, sysid=1),
        flight_records(2.0, version=2, sysid=2, key=KEY),
        flight_records(2.0, version=2, sysid=3),
        gcs_records(2.0),
    )
    ix = ts.scan_bytes(tlog_bytes(recs))
    _conserved(ix)
    assert ix.count == len(recs) and ix.garbage_bytes == 0 and ix.truncated_bytes == 0
    assert ix.crc_ok.all() and ix.known.all()
    assert [int(t) for t in ix.t_us] == [t for t, _ in recs]
    assert [ix.packet(k) for k in range(ix.count)] == [p for _, p in recs]
    assert set(ix.version[ix.sysid == 1]) == {1} and set(ix.version[ix.sysid != 1]) == {2}
    assert ix.signed[ix.sysid == 2].all() and not ix.signed[ix.sysid != 2].any()
    s = ts.summarize(ix)
    assert s.mavlink_versions == {"1": int((ix.sysid == 1).sum()), "2": int((ix.sysid != 1).sum())}
    assert s.signed == int((ix.sysid == 2).sum())
    assert s.by_type["LOCAL_POSITION_NED"] == 120 and s.by_type["HEARTBEAT"] == 8
    assert s.by_system == {
        "1/1": int((ix.sysid == 1).sum()),
        "2/1": int((ix.sysid == 2).sum()),
        "3/1": int((ix.sysid == 3).sum()),
        "255/190": 2,
    }
    assert [a.system_id for a in ts.autopilots(ix)] == [1, 2, 3]  # the GCS is not one


def test_vectorized_crc_agrees_with_the_per_packet_crc_and_catches_corruption():
    rng = random.Random(5)
    d, mav = packer(2)
    recs = flight_records(1.0, version=2) + flight_records(1.0, version=1)
    # long packets too (the CRC loop runs longest first)
    for k in range(5):
        m = d.MAVLink_statustext_message(4, (b"x" * (10 + 8 * k)), 0, 0)
        recs.append((recs[-1][0] + 1000, bytes(m.pack(mav))))
    data = bytearray(tlog_bytes(recs))
    ix = ts.scan_bytes(bytes(data))
    assert ix.crc_ok.all()
    bad = set()
    for k in rng.sample(range(ix.count), 10):  # flip one payload byte of 10 packets
        o = int(ix.offset[k]) + (10 if ix.version[k] == 2 else 6)
        data[o] ^= 0x40
        bad.add(k)
    ix2 = ts.scan_bytes(bytes(data))
    assert ix2.count == ix.count
    assert set(np.flatnonzero(~ix2.crc_ok)) == bad
    for k in range(ix2.count):
        assert ts.packet_crc_ok(ix2.packet(k)) == bool(ix2.crc_ok[k])
    assert ts.summarize(ix2).bad_crc == 10


def test_garbage_in_the_middle_is_skipped_and_every_record_is_kept():
    recs = flight_records(3.0)
    rng = random.Random(1)
    pieces = []
    garbage = 0
    for k, (t, p) in enumerate(recs):
        pieces.append(struct.pack(">Q", t) + p)
        if k in (10, 50, 51, 100):
            # random bytes, including start bytes that do not line up
            g = bytes(
                rng.choice([0xFD, 0xFE, rng.randrange(256)]) for _ in range(rng.randrange(1, 300))
            )
            pieces.append(g)
            garbage += len(g)
    ix = ts.scan_bytes(b"".join(pieces))
    _conserved(ix)
    assert ix.count == len(recs)
    assert [ix.packet(k) for k in range(ix.count)] == [p for _, p in recs]
    assert ix.garbage_bytes == garbage and ix.garbage_runs == 4  # 50 and 51: two


def test_a_truncated_last_record_leaves_the_others():
    data = tlog_bytes(flight_records(1.0))
    for cut in (1, 5, 9, 12, 20):
        ix = ts.scan_bytes(data[:-cut])
        _conserved(ix)
        last_len = 8 + len(flight_records(1.0)[-1][1])
        assert ix.count == len(flight_records(1.0)) - 1 and ix.truncated_bytes == last_len - cut
        assert ix.garbage_bytes == 0


def test_mavproxy_link_bits_in_the_timestamps_change_nothing_but_the_timestamps():
    a = ts.scan_bytes(tlog_bytes(flight_records(2.0)))
    b = ts.scan_bytes(tlog_bytes(flight_records(2.0, link_bits=2)))
    assert a.count == b.count and np.array_equal(a.msgid, b.msgid)
    assert np.array_equal(a.t_us | 2, b.t_us)


def test_autopilot_choice_needs_compid_1_a_real_autopilot_and_positions():
    recs = merge(
        flight_records(2.0, sysid=1, positions=False, autopilot=ARDUPILOT),
        flight_records(2.0, sysid=7),
        gcs_records(2.0),
    )
    ix = ts.scan_bytes(tlog_bytes(recs))
    aps = ts.autopilots(ix)
    assert [(a.system_id, a.autopilot, a.position_samples) for a in aps] == [
        (1, ARDUPILOT, 0),
        (7, 12, 40),
    ]
    s = ts.summarize(ix)
    assert s.position_samples == 40 and s.rates_hz["LOCAL_POSITION_NED"] > 0
    assert ts.summarize(ix, system_id=1).position_samples == 0


def test_largest_gaps_are_reported_largest_first():
    recs = flight_records(4.0, rate_hz=10)
    recs = [
        (t + (3_000_000 if k > 20 else 0) + (7_000_000 if k > 60 else 0), p)
        for k, (t, p) in enumerate(recs)
    ]
    s = ts.summarize(ts.scan_bytes(tlog_bytes(recs)))
    assert s.largest_gaps[0]["gap_s"] > 7.0 and 3.0 < s.largest_gaps[1]["gap_s"] < 3.2
    assert s.position_gaps[0]["gap_s"] > 7.0


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=3000))
def test_any_bytes_scan_without_an_exception(data):
    ix = ts.scan_bytes(data)
    _conserved(ix)
    ts.summarize(ix)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 150), st.binary(max_size=60)), max_size=6), st.integers(0, 40)
)
def test_garbage_anywhere_keeps_scanning(inserts, cut):
    recs = flight_records(1.0, rate_hz=10)
    blobs = [struct.pack(">Q", t) + p for t, p in recs]
    for pos, junk in inserts:
        blobs.insert(min(pos, len(blobs)), junk)
    data = b"".join(blobs)
    data = data[: len(data) - cut]
    ix = ts.scan_bytes(data)
    _conserved(ix)
    good = {ix.packet(k) for k in np.flatnonzero(ix.good)}
    # every record not touched by garbage or the cut is found
    assert len(good & {p for _, p in recs}) >= len(recs) - 3 * len(inserts) - 2
