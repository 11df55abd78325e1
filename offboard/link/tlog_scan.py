"""Fast tlog scanner: split records by the packets' headers, check every CRC at once. No decoding.

A tlog is a sequence of records: an 8-byte big-endian microsecond Unix timestamp, then one raw
MAVLink 1 or 2 packet (signed or not). MAVProxy puts its link number in the low 2 bits of the
timestamp; that is 3 µs at most and is ignored here.

The walk reads only the start byte and the length (and the signed flag) of each packet, so it
runs at several hundred thousand records per second in plain Python; sysid, compid, msgid and
the CRCs are then taken for all records at once with numpy. A record is accepted when its start
byte and length fit and either the record after it lines up (starts with a MAVLink start byte,
or the file ends) with its timestamp within a day of the last good one, or its own CRC is
right; after garbage (resynchronizing) the timestamp must fit in both cases. A record cut short
at the end of the file is reported as truncated.

Pure: bytes in, a ``TlogIndex`` out (no files, no clock).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink

V1, V2 = 0xFE, 0xFD
TS_LEN = 8
SIG_LEN = 13
MAX_TS_JUMP_US = 86_400 * 10**6  # resync: a candidate timestamp within a day of the last one

MSG_HEARTBEAT = 0
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_SET_ATTITUDE_TARGET = 82
MAV_AUTOPILOT_INVALID = 8
_NOT_AUTOPILOT_TYPES = {6, 18, 26, 27}  # GCS, ONBOARD_CONTROLLER, GIMBAL, ADSB


def _crc_tables() -> tuple[np.ndarray, np.ndarray, dict[int, str]]:
    """(known[msgid], crc_extra[msgid], names) for every id of the ardupilotmega dialect."""
    known = np.zeros(1 << 24, dtype=bool)
    extra = np.zeros(1 << 24, dtype=np.uint8)
    names: dict[int, str] = {}
    for mid, cls in mavlink.mavlink_map.items():
        known[mid] = True
        extra[mid] = cls.crc_extra
        names[mid] = cls.msgname
    return known, extra, names


_KNOWN, _CRC_EXTRA, MSG_NAMES = _crc_tables()


def type_name(msgid: int) -> str:
    """The dialect's message name, or UNKNOWN_<id>."""
    return MSG_NAMES.get(int(msgid), f"UNKNOWN_{int(msgid)}")


def x25_crc(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX (X.25) over data (a slow path for single packets)."""
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def packet_crc_ok(packet: bytes | bytearray | memoryview) -> bool:
    """Does one framed packet carry the right CRC for a known message id?"""
    if len(packet) < 8:
        return False
    if packet[0] == V1:
        mid, hl, sig = packet[5], 6, 0
    elif packet[0] == V2 and len(packet) >= 12:
        mid, hl, sig = (
            packet[7] | packet[8] << 8 | packet[9] << 16,
            10,
            (SIG_LEN if packet[2] & 1 else 0),
        )
    else:
        return False
    if not _KNOWN[mid]:
        return False
    end = len(packet) - sig - 2
    if end < hl:
        return False
    crc = x25_crc(packet[1:end])
    crc = x25_crc(bytes([int(_CRC_EXTRA[mid])]), crc)
    return crc == (packet[end] | packet[end + 1] << 8)


@dataclass
class TlogIndex:
    """Every record of a tlog: where its packet is and what its header says (arrays of N)."""

    data: bytes
    offset: np.ndarray  # int64, start of the packet (its start byte) in data
    length: np.ndarray  # int64, packet length incl. CRC and signature
    t_us: np.ndarray  # int64, record timestamp (µs since the Unix epoch)
    version: np.ndarray  # uint8, 1 or 2
    sysid: np.ndarray  # uint8
    compid: np.ndarray  # uint8
    msgid: np.ndarray  # int64
    signed: np.ndarray  # bool
    known: np.ndarray  # bool, message id in the dialect
    crc_ok: np.ndarray  # bool, CRC right (False for unknown ids)
    garbage_bytes: int = 0
    garbage_runs: int = 0  # separate stretches of skipped bytes
    truncated_bytes: int = 0  # bytes of a last record cut short
    file_size: int = 0

    @property
    def count(self) -> int:
        return int(self.offset.size)

    @property
    def good(self) -> np.ndarray:
        """Records that decode: known id and right CRC."""
        return self.known & self.crc_ok

    def packet(self, k: int) -> bytes:
        o = int(self.offset[k])
        return self.data[o : o + int(self.length[k])]

    def payload(self, k: int) -> bytes:
        """The payload bytes of record k (v2 trailing-zero truncation not undone)."""
        o, n = int(self.offset[k]), int(self.length[k])
        if self.version[k] == 1:
            return self.data[o + 6 : o + n - 2]
        sig = SIG_LEN if self.signed[k] else 0
        return self.data[o + 10 : o + n - 2 - sig]


def _walk(data: bytes) -> tuple[list[int], list[int], int, int, int]:
    """Record boundaries: (packet offsets, packet lengths, garbage bytes, garbage runs,
    truncated bytes). The hot loop: only start bytes and lengths are read."""
    n = len(data)
    offs: list[int] = []
    lens: list[int] = []
    add_off, add_len = offs.append, lens.append
    garbage = runs = truncated = 0
    i = 0
    in_sync = True
    last_ts = -1
    while i + TS_LEN < n:
        j = i + TS_LEN
        b = data[j]
        if b == V2:
            length = 12 + data[j + 1] + (SIG_LEN if data[j + 2] & 1 else 0) if j + 2 < n else -1
        elif b == V1:
            length = 8 + data[j + 1] if j + 1 < n else -1
        else:
            length = 0
        end = j + length
        if in_sync:
            if length > 0 and end <= n:
                nxt = end + TS_LEN
                ts = int.from_bytes(data[i:j], "big")
                if (
                    (nxt >= n or data[nxt] == V2 or data[nxt] == V1)
                    and (last_ts < 0 or abs(ts - last_ts) <= MAX_TS_JUMP_US)
                ) or packet_crc_ok(data[j:end]):
                    add_off(j)
                    add_len(length)
                    last_ts = ts
                    i = end
                    continue
            elif length != 0:  # a start byte whose packet runs past the end: cut short
                truncated = n - i
                return offs, lens, garbage, runs, truncated
            in_sync = False
            runs += 1
        # resynchronizing: the timestamp must fit, and the next record line up or the CRC too
        if length > 0 and end <= n:
            nxt = end + TS_LEN
            ts = int.from_bytes(data[i:j], "big")
            ok = last_ts < 0 or abs(ts - last_ts) <= MAX_TS_JUMP_US
            if ok and not (nxt >= n or data[nxt] == V2 or data[nxt] == V1):
                ok = packet_crc_ok(data[j:end])  # followed by garbage: its CRC must be right
            if ok:
                in_sync = True
                last_ts = ts
                add_off(j)
                add_len(length)
                i = end
                continue
        garbage += 1
        i += 1
    tail = n - i
    if tail > 0:
        if in_sync and offs and i == offs[-1] + lens[-1]:
            truncated = tail  # a record header cut short
        else:
            garbage += tail
            if in_sync:
                runs += 1
    return offs, lens, garbage, runs, truncated


def _crc_all(
    arr: np.ndarray, off: np.ndarray, length: np.ndarray, signed: np.ndarray, msgid: np.ndarray
) -> np.ndarray:
    """CRC check of every packet at once: one numpy pass per byte column, longest first.

    Column c of packet k is byte 1 + c of the packet while c < covered (header after the start
    byte, payload), then the message's crc_extra at c == covered.
    """
    n = off.size
    ok = np.zeros(n, dtype=bool)
    if n == 0:
        return ok
    covered = length - 3 - np.where(signed, SIG_LEN, 0)
    order = np.argsort(-covered, kind="stable")
    cov = covered[order]
    o = off[order] + 1
    extra = _CRC_EXTRA[msgid[order]].astype(np.uint32)
    neg = -cov  # ascending
    crc = np.full(n, 0xFFFF, dtype=np.uint32)
    for c in range(int(cov[0]) + 1):
        m = int(np.searchsorted(neg, -c, side="right"))  # rows with cov >= c
        lo = int(np.searchsorted(neg, -c, side="left"))  # rows with cov > c
        b = np.empty(m, dtype=np.uint32)
        b[:lo] = arr[o[:lo] + c]
        b[lo:m] = extra[lo:m]
        tmp = (b ^ crc[:m]) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc[:m] = ((crc[:m] >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    end = o + cov
    got = arr[end].astype(np.uint32) | (arr[end + 1].astype(np.uint32) << 8)
    ok[order] = crc == got
    return ok


def scan_bytes(data: bytes) -> TlogIndex:
    """Index every record of tlog bytes (pure; never raises on any input)."""
    offs, lens, garbage, runs, truncated = _walk(data)
    arr = np.frombuffer(data, dtype=np.uint8)
    off = np.asarray(offs, dtype=np.int64)
    length = np.asarray(lens, dtype=np.int64)
    n = off.size
    if n:
        magic = arr[off]
        v2 = magic == V2
        version = np.where(v2, 2, 1).astype(np.uint8)
        signed = v2 & ((arr[np.minimum(off + 2, arr.size - 1)] & 1) == 1)
        sysid = np.where(v2, arr[np.minimum(off + 5, arr.size - 1)], arr[off + 3])
        compid = np.where(v2, arr[np.minimum(off + 6, arr.size - 1)], arr[off + 4])
        mid2 = (
            arr[np.minimum(off + 7, arr.size - 1)].astype(np.int64)
            | arr[np.minimum(off + 8, arr.size - 1)].astype(np.int64) << 8
            | arr[np.minimum(off + 9, arr.size - 1)].astype(np.int64) << 16
        )
        msgid = np.where(v2, mid2, arr[off + 5].astype(np.int64))
        ts_bytes = arr[(off - TS_LEN)[:, None] + np.arange(TS_LEN)[None, :]]
        t_us = np.ascontiguousarray(ts_bytes).view(">u8").reshape(n).astype(np.int64)
        known = _KNOWN[msgid]
        crc_ok = _crc_all(arr, off, length, signed, msgid) & known
    else:
        version = sysid = compid = np.zeros(0, dtype=np.uint8)
        signed = known = crc_ok = np.zeros(0, dtype=bool)
        msgid = t_us = np.zeros(0, dtype=np.int64)
    return TlogIndex(
        data,
        off,
        length,
        t_us,
        version,
        sysid.astype(np.uint8),
        compid.astype(np.uint8),
        msgid,
        signed,
        known,
        crc_ok,
        garbage,
        runs,
        truncated,
        len(data),
    )


# --- summary of a scan ---------------------------------------------------------------------------


@dataclass
class AutopilotInfo:
    """A system that sent an autopilot HEARTBEAT from component 1."""

    system_id: int
    autopilot: int
    vehicle_type: int
    position_samples: int  # LOCAL_POSITION_NED records from (system_id, 1) that decode
    first_heartbeat: int  # record index


def autopilots(ix: TlogIndex) -> list[AutopilotInfo]:
    """Autopilot systems in order of their first HEARTBEAT: compid 1, non-zero sysid, an
    autopilot other than MAV_AUTOPILOT_INVALID, not a GCS/onboard/gimbal/ADSB type."""
    good = ix.good
    hb = np.flatnonzero(good & (ix.msgid == MSG_HEARTBEAT) & (ix.compid == 1) & (ix.sysid != 0))
    found: dict[int, AutopilotInfo] = {}
    for k in hb:
        sysid = int(ix.sysid[k])
        if sysid in found:
            continue
        p = ix.payload(int(k))
        vtype = p[4] if len(p) > 4 else 0
        ap = p[5] if len(p) > 5 else 0
        if ap == MAV_AUTOPILOT_INVALID or vtype in _NOT_AUTOPILOT_TYPES:
            continue
        lpn = good & (ix.msgid == MSG_LOCAL_POSITION_NED) & (ix.sysid == sysid) & (ix.compid == 1)
        found[sysid] = AutopilotInfo(sysid, int(ap), int(vtype), int(np.count_nonzero(lpn)), int(k))
    return list(found.values())


def _gaps(t_us: np.ndarray, top: int) -> list[dict[str, float]]:
    """The ``top`` largest gaps between consecutive timestamps, s, with where they start."""
    if t_us.size < 2:
        return []
    d = np.diff(t_us)
    idx = np.argsort(-d, kind="stable")[:top]
    return [
        {"gap_s": round(float(d[i]) / 1e6, 6), "after_s": round(float(t_us[i] - t_us[0]) / 1e6, 6)}
        for i in idx
    ]


@dataclass
class ScanSummary:
    """What ``--summary-only`` reports (JSON-ready through ``to_json``)."""

    messages: int
    by_type: dict[str, int]
    by_system: dict[str, int]
    bad_data: int
    bad_crc: int
    unknown_ids: int
    garbage_bytes: int
    garbage_runs: int
    truncated_bytes: int
    span_s: float
    mavlink_versions: dict[str, int]
    signed: int
    rates_hz: dict[str, float]
    largest_gaps: list[dict[str, float]]
    position_gaps: list[dict[str, float]]
    autopilots: list[dict[str, Any]]
    position_samples: int
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


def summarize(ix: TlogIndex, system_id: int | None = None, top_gaps: int = 5) -> ScanSummary:
    """Counts by type and system, rates, gaps, bad data, span and versions of a scan."""
    good = ix.good
    ids, counts = np.unique(ix.msgid[good], return_counts=True)
    by_type = {
        type_name(i): int(c)
        for i, c in sorted(zip(ids, counts, strict=True), key=lambda x: (-x[1], int(x[0])))
    }
    keys = ix.sysid[good].astype(np.int64) * 256 + ix.compid[good].astype(np.int64)
    sk, sc = np.unique(keys, return_counts=True)
    by_system = {f"{int(k) >> 8}/{int(k) & 255}": int(c) for k, c in zip(sk, sc, strict=True)}
    bad_crc = int(np.count_nonzero(ix.known & ~ix.crc_ok))
    unknown = int(np.count_nonzero(~ix.known))
    t = ix.t_us
    span_s = float(t.max() - t.min()) / 1e6 if t.size else 0.0
    aps = autopilots(ix)
    chosen = (
        next((a for a in aps if a.system_id == system_id), None)
        if system_id
        else next((a for a in aps if a.position_samples), aps[0] if aps else None)
    )
    rates: dict[str, float] = {}
    position_gaps: list[dict[str, float]] = []
    if chosen is not None:
        mine = good & (ix.sysid == chosen.system_id)
        mids, mc = np.unique(ix.msgid[mine], return_counts=True)
        for i, c in sorted(zip(mids, mc, strict=True), key=lambda p: -p[1]):
            rates[type_name(i)] = round(int(c) / span_s, 3) if span_s > 0 else 0.0
        lp = t[mine & (ix.msgid == MSG_LOCAL_POSITION_NED) & (ix.compid == 1)]
        position_gaps = _gaps(lp, top_gaps)
    versions = {
        "1": int(np.count_nonzero(ix.version == 1)),
        "2": int(np.count_nonzero(ix.version == 2)),
    }
    return ScanSummary(
        messages=ix.count,
        by_type=by_type,
        by_system=by_system,
        bad_data=bad_crc + unknown,
        bad_crc=bad_crc,
        unknown_ids=unknown,
        garbage_bytes=ix.garbage_bytes,
        garbage_runs=ix.garbage_runs,
        truncated_bytes=ix.truncated_bytes,
        span_s=span_s,
        mavlink_versions={k: v for k, v in versions.items() if v},
        signed=int(ix.signed.sum()),
        rates_hz=rates,
        largest_gaps=_gaps(np.sort(t), top_gaps),
        position_gaps=position_gaps,
        autopilots=[
            {
                "system_id": a.system_id,
                "autopilot": a.autopilot,
                "type": a.vehicle_type,
                "position_samples": a.position_samples,
            }
            for a in aps
        ],
        position_samples=chosen.position_samples if chosen is not None else 0,
    )
