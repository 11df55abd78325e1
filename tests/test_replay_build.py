"""Hand-built tlogs for the replay tests (MAVLink 1 and 2, signed, several systems), and checks
that pymavlink's own reader reads them as we mean them."""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as d1
from pymavlink.dialects.v20 import ardupilotmega as d2

T0_UNIX_US = 1_700_000_000_000_000
KEY = bytes(range(32))
PX4, ARDUPILOT, INVALID = 12, 3, 8
QUAD, GCS = 2, 6


def packer(version: int = 2, sysid: int = 1, compid: int = 1, key: bytes | None = None):
    """(dialect module, MAVLink packer) for one sender."""
    d = d1 if version == 1 else d2
    mav = d.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = 300_000_000_000
    return d, mav


def flight_records(
    seconds: float = 3.0,
    rate_hz: float = 20.0,
    version: int = 2,
    key: bytes | None = None,
    sysid: int = 1,
    autopilot: int = PX4,
    positions: bool = True,
    link_bits: int = 0,
    t0_us: int = T0_UNIX_US,
    boot_ms0: int = 10_000,
) -> list[tuple[int, bytes]]:
    """A vehicle's telemetry: HEARTBEAT at 1 Hz, ATTITUDE and LOCAL_POSITION_NED at rate_hz,
    a slow climb north. Returns (record µs, packet bytes); link_bits go in the low 2 bits."""
    d, mav = packer(version, sysid, 1, key)
    out: list[tuple[int, bytes]] = []
    n = round(seconds * rate_hz)
    for k in range(n):
        t_ms = boot_ms0 + round(k * 1000 / rate_hz)
        t_us = t0_us + (t_ms - boot_ms0) * 1000
        if k % round(rate_hz) == 0:
            hb = d.MAVLink_heartbeat_message(QUAD, autopilot, 1, 0, 4, 3)
            out.append(((t_us | link_bits), bytes(hb.pack(mav))))
        x = 0.1 * k / rate_hz
        att = d.MAVLink_attitude_message(t_ms, 0.01, -0.02, 0.1 * math.sin(k / 10), 0.0, 0.0, 0.0)
        out.append(((t_us + 100) | link_bits, bytes(att.pack(mav))))
        if positions:
            lpn = d.MAVLink_local_position_ned_message(
                t_ms, x, 0.0, -0.05 * k / rate_hz, 0.1, 0.0, -0.05
            )
            out.append(((t_us + 200) | link_bits, bytes(lpn.pack(mav))))
    return out


def gcs_records(
    seconds: float = 3.0, version: int = 2, sysid: int = 255, t0_us: int = T0_UNIX_US
) -> list[tuple[int, bytes]]:
    """A ground station's HEARTBEAT at 1 Hz (autopilot INVALID, type GCS)."""
    d, mav = packer(version, sysid, 190)
    return [
        (
            t0_us + k * 1_000_000 + 500,
            bytes(d.MAVLink_heartbeat_message(GCS, INVALID, 0, 0, 4, 3).pack(mav)),
        )
        for k in range(int(seconds))
    ]


def merge(*streams: list[tuple[int, bytes]]) -> list[tuple[int, bytes]]:
    return sorted((r for s in streams for r in s), key=lambda r: r[0])


def tlog_bytes(records: list[tuple[int, bytes]]) -> bytes:
    return b"".join(struct.pack(">Q", t) + p for t, p in records)


def write_tlog(path: Path, records: list[tuple[int, bytes]] | bytes) -> Path:
    path.write_bytes(records if isinstance(records, bytes) else tlog_bytes(records))
    return path


# --- the builder makes what pymavlink reads ------------------------------------------------------


def _read_with_pymavlink(path: Path) -> list:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while (m := conn.recv_msg()) is not None:
        out.append(m)
    return out


def test_pymavlink_reads_the_built_logs(tmp_path):
    for version, key in ((1, None), (2, None), (2, KEY)):
        recs = flight_records(seconds=2.0, version=version, key=key)
        msgs = _read_with_pymavlink(write_tlog(tmp_path / f"v{version}.tlog", recs))
        types = [m.get_type() for m in msgs]
        assert len(msgs) == len(recs) and "BAD_DATA" not in types
        assert types.count("LOCAL_POSITION_NED") == 40 and types.count("HEARTBEAT") == 2
        first = recs[0][1]
        assert first[0] == (0xFE if version == 1 else 0xFD)
        if key is not None:
            assert first[2] & 1 and len(first) == 12 + first[1] + 13
