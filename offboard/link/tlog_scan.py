"""Fast tlog scanner: split records by the packets' headers, check every CRC at once. No decoding.

A tlog is a sequence of records: an 8-byte big-endian microsecond Unix timestamp, then one raw
MAVLink 1 or 2 packet (signed or not). MAVProxy puts its link number in the low 2 bits of the
timestamp; that is 3 µs at most and is ignored here.

The records are split by ``offboard.protocol.tlog.walk_records`` (the one tlog reader: it
reads only start bytes and lengths unless it must resynchronize); sysid, compid, msgid and the
CRCs are then taken for all records at once with numpy (``framing.crc_ok_all``).

Pure: bytes in, a ``TlogIndex`` out (no files, no clock).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offboard.protocol import framing, ids
from offboard.protocol.framing import packet_crc_ok as packet_crc_ok
from offboard.protocol.tlog import STAMP_LEN, choose_autopilot, walk_records
from offboard.protocol.tlog import AutopilotInfo as AutopilotInfo

MSG_HEARTBEAT = ids.MSG_HEARTBEAT
MSG_ATTITUDE = ids.MSG_ATTITUDE
MSG_LOCAL_POSITION_NED = ids.MSG_LOCAL_POSITION_NED
MSG_SET_ATTITUDE_TARGET = ids.MSG_SET_ATTITUDE_TARGET


def type_name(msgid: int) -> str:
    """The dialect's message name, or UNKNOWN_<id>."""
    return framing.crc_tables().names.get(int(msgid), f"UNKNOWN_{int(msgid)}")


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
        o = int(self.offset[k])
        lo, hi = framing.payload_bounds(
            int(self.version[k]), int(self.length[k]), bool(self.signed[k])
        )
        return self.data[o + lo : o + hi]


def scan_bytes(data: bytes) -> TlogIndex:
    """Index every record of tlog bytes (pure; never raises on any input)."""
    walk = walk_records(data)
    arr = np.frombuffer(data, dtype=np.uint8)
    off = np.asarray(walk.offsets, dtype=np.int64)
    length = np.asarray(walk.lengths, dtype=np.int64)
    n = off.size
    if n:
        h = framing.headers_all(arr, off)
        version, signed, sysid, compid, msgid = h.version, h.signed, h.sysid, h.compid, h.msgid
        ts_bytes = arr[(off - STAMP_LEN)[:, None] + np.arange(STAMP_LEN)[None, :]]
        t_us = np.ascontiguousarray(ts_bytes).view(">u8").reshape(n).astype(np.int64)
        known = framing.crc_tables().lookup(msgid)[0]
        crc_ok = framing.crc_ok_all(arr, off, length, signed, msgid) & known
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
        walk.garbage_bytes,
        walk.garbage_runs,
        walk.truncated_bytes,
        len(data),
    )


# --- summary of a scan ---------------------------------------------------------------------------


def autopilots(ix: TlogIndex) -> list[AutopilotInfo]:
    """Autopilot systems in order of their first HEARTBEAT: compid 1, non-zero sysid, an
    autopilot other than MAV_AUTOPILOT_INVALID, not a GCS/onboard/gimbal/ADSB type."""
    good = ix.good
    hb = np.flatnonzero(
        good & (ix.msgid == MSG_HEARTBEAT) & (ix.compid == ids.COMP_AUTOPILOT1) & (ix.sysid != 0)
    )
    found: dict[int, AutopilotInfo] = {}
    for k in hb:
        sysid = int(ix.sysid[k])
        if sysid in found:
            continue
        p = ix.payload(int(k))  # HEARTBEAT: custom_mode (4 bytes), type, autopilot, ...
        vtype = p[4] if len(p) > 4 else 0
        ap = p[5] if len(p) > 5 else 0
        if not ids.is_autopilot(sysid, ids.COMP_AUTOPILOT1, ap, vtype):
            continue
        lpn = (
            good
            & (ix.msgid == MSG_LOCAL_POSITION_NED)
            & (ix.sysid == sysid)
            & (ix.compid == ids.COMP_AUTOPILOT1)
        )
        found[sysid] = AutopilotInfo(sysid, int(ap), int(vtype), int(np.count_nonzero(lpn)), int(k))
    return list(found.values())


def _gaps(t_us: np.ndarray, top: int) -> list[dict[str, float]]:
    """The ``top`` largest gaps between consecutive timestamps, s, with where they start."""
    if t_us.size < 2:
        return []
    d = np.diff(t_us)
    idx = np.argsort(-d, kind="stable")[:top]
    return [
        {
            "gap_s": round(float(d[i]) / 1e6, 6),
            "after_s": round((float(t_us[i]) - float(t_us[0])) / 1e6, 6),
        }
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
    type_ids, counts = np.unique(ix.msgid[good], return_counts=True)
    by_type = {
        type_name(i): int(c)
        for i, c in sorted(zip(type_ids, counts, strict=True), key=lambda x: (-x[1], int(x[0])))
    }
    keys = ix.sysid[good].astype(np.int64) * 256 + ix.compid[good].astype(np.int64)
    sk, sc = np.unique(keys, return_counts=True)
    by_system = {f"{int(k) >> 8}/{int(k) & 255}": int(c) for k, c in zip(sk, sc, strict=True)}
    bad_crc = int(np.count_nonzero(ix.known & ~ix.crc_ok))
    unknown = int(np.count_nonzero(~ix.known))
    t = ix.t_us
    span_s = (float(t.max()) - float(t.min())) / 1e6 if t.size else 0.0  # no wrap on garbage
    aps = autopilots(ix)
    chosen = choose_autopilot(aps, system_id or None)
    rates: dict[str, float] = {}
    position_gaps: list[dict[str, float]] = []
    if chosen is not None:
        mine = good & (ix.sysid == chosen.system_id)
        mids, mc = np.unique(ix.msgid[mine], return_counts=True)
        for i, c in sorted(zip(mids, mc, strict=True), key=lambda p: -p[1]):
            rates[type_name(i)] = round(int(c) / span_s, 3) if span_s > 0 else 0.0
        lp = t[mine & (ix.msgid == MSG_LOCAL_POSITION_NED) & (ix.compid == ids.COMP_AUTOPILOT1)]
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
