"""MAVLink packet framing: lengths from headers, header fields, X.25 CRC, signature strip.

A packet is ``magic, header, payload, crc (2, little-endian)`` and, for a signed MAVLink 2
packet, a 13-byte signature after the CRC. MAVLink 1 (0xFE): 6 header bytes
``magic len seq sysid compid msgid``. MAVLink 2 (0xFD): 10 header bytes
``magic len incompat compat seq sysid compid msgid(3, little-endian)``; incompat bit 0 = signed.
The CRC (CRC-16/MCRF4XX) covers the header after the magic byte and the payload, then the
message's crc_extra byte.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cache
from typing import NamedTuple

import numpy as np

from offboard.protocol.dialect import mavlink

V1_MAGIC = 0xFE
V2_MAGIC = 0xFD
MAGICS = (V1_MAGIC, V2_MAGIC)
IFLAG_SIGNED = 0x01
V1_HEADER_LEN = 6
V2_HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
V1_MIN_LEN = V1_HEADER_LEN + CRC_LEN  # 8: empty payload
V2_MIN_LEN = V2_HEADER_LEN + CRC_LEN  # 12

Buffer = bytes | bytearray | memoryview


def packet_length(data: Buffer, i: int = 0) -> int | None:
    """Length (bytes, signature included) of the packet starting at data[i], from its header.

    None when data[i] is not a start byte or the header is cut before the length (v1) or the
    incompat flags (v2).
    """
    n = len(data)
    if i >= n:
        return None
    magic = data[i]
    if magic == V2_MAGIC:
        if i + 2 >= n:
            return None
        return V2_MIN_LEN + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
    if magic == V1_MAGIC:
        return V1_MIN_LEN + data[i + 1] if i + 1 < n else None
    return None


class Header(NamedTuple):
    """The routing fields of a framed packet (v1: incompat_flags 0)."""

    version: int  # 1 or 2
    msg_id: int
    system: int
    component: int
    incompat_flags: int


# byte offsets of the header fields from the start byte
V1_SYSID, V1_COMPID, V1_MSGID = 3, 4, 5
V2_INCOMPAT, V2_SYSID, V2_COMPID, V2_MSGID = 2, 5, 6, 7


def header(packet: Buffer) -> Header:
    """Header fields of a framed packet (at least V1_MIN_LEN / V2_MIN_LEN bytes)."""
    if packet[0] == V1_MAGIC:
        return Header(1, packet[V1_MSGID], packet[V1_SYSID], packet[V1_COMPID], 0)
    m = V2_MSGID
    msg_id = packet[m] | (packet[m + 1] << 8) | (packet[m + 2] << 16)
    return Header(2, msg_id, packet[V2_SYSID], packet[V2_COMPID], packet[V2_INCOMPAT])


@dataclass(frozen=True)
class Headers:
    """Header fields of N packets (arrays of N), the vectorized form of ``header``."""

    version: np.ndarray  # uint8, 1 or 2
    signed: np.ndarray  # bool
    sysid: np.ndarray  # uint8
    compid: np.ndarray  # uint8
    msgid: np.ndarray  # int64


def headers_all(arr: np.ndarray, off: np.ndarray) -> Headers:
    """Header fields of the packets starting at ``off`` (int64 (N,), N > 0) in uint8 ``arr``.

    Reads past the end of arr are clamped to its last byte (a v1 packet there has no v2 fields).
    """
    last = arr.size - 1

    def at(k: int) -> np.ndarray:
        return arr[np.minimum(off + k, last)]

    v2 = arr[off] == V2_MAGIC
    mid2 = (
        at(V2_MSGID).astype(np.int64)
        | at(V2_MSGID + 1).astype(np.int64) << 8
        | at(V2_MSGID + 2).astype(np.int64) << 16
    )
    return Headers(
        version=np.where(v2, 2, 1).astype(np.uint8),
        signed=v2 & ((at(V2_INCOMPAT) & IFLAG_SIGNED) == IFLAG_SIGNED),
        sysid=np.where(v2, at(V2_SYSID), arr[off + V1_SYSID]).astype(np.uint8),
        compid=np.where(v2, at(V2_COMPID), arr[off + V1_COMPID]).astype(np.uint8),
        msgid=np.where(v2, mid2, arr[off + V1_MSGID].astype(np.int64)),
    )


def is_signed(packet: Buffer) -> bool:
    return len(packet) >= V2_MIN_LEN and packet[0] == V2_MAGIC and bool(packet[2] & IFLAG_SIGNED)


# --- CRC -------------------------------------------------------------------------------------


def x25_crc(data: Buffer, crc: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX (X.25) of data, continuing from ``crc`` (pymavlink's routine)."""
    acc = mavlink.x25crc()
    acc.crc = crc
    acc.accumulate(bytes(data))
    return int(acc.crc)


def crc_extra(msg_id: int) -> int | None:
    """The dialect's crc_extra byte for a message id, None if the id is unknown."""
    cls = mavlink.mavlink_map.get(msg_id)
    return None if cls is None else int(cls.crc_extra)


def frame_crc(packet_without_crc: Buffer, extra: int) -> int:
    """The CRC of a packet given its bytes up to the CRC (magic byte included) and crc_extra."""
    return x25_crc(bytes([extra]), x25_crc(memoryview(bytes(packet_without_crc))[1:]))


def packet_crc_ok(packet: Buffer) -> bool:
    """Does one framed packet carry the right CRC for a message id the dialect knows?"""
    if len(packet) < V1_MIN_LEN:
        return False
    if packet[0] == V1_MAGIC:
        hl, sig = V1_HEADER_LEN, 0
    elif packet[0] == V2_MAGIC and len(packet) >= V2_MIN_LEN:
        hl, sig = V2_HEADER_LEN, (SIGNATURE_LEN if packet[2] & IFLAG_SIGNED else 0)
    else:
        return False
    extra = crc_extra(header(packet).msg_id)
    end = len(packet) - sig - CRC_LEN
    if extra is None or end < hl:
        return False
    return frame_crc(packet[:end], extra) == (packet[end] | packet[end + 1] << 8)


@dataclass(frozen=True)
class CrcTables:
    """The dialect's message ids (K,) int64 ascending, their crc_extra (K,) uint8, their names."""

    ids: np.ndarray
    extras: np.ndarray
    names: dict[int, str]

    def lookup(self, msgid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(known (N,) bool, crc_extra (N,) uint8, 0 where unknown) of message ids (N,)."""
        mid = np.asarray(msgid, dtype=np.int64)
        i = np.minimum(np.searchsorted(self.ids, mid), self.ids.size - 1)
        known = self.ids[i] == mid
        return known, np.where(known, self.extras[i], 0).astype(np.uint8)


@cache
def crc_tables() -> CrcTables:
    """The dialect's tables for vectorized checks (built once, on first use)."""
    pairs = sorted((mid, cls.crc_extra) for mid, cls in mavlink.mavlink_map.items())
    ids = np.array([mid for mid, _ in pairs], dtype=np.int64)
    extras = np.array([extra for _, extra in pairs], dtype=np.uint8)
    names = {mid: cls.msgname for mid, cls in mavlink.mavlink_map.items()}
    return CrcTables(ids, extras, names)


def crc_ok_all(
    arr: np.ndarray, off: np.ndarray, length: np.ndarray, signed: np.ndarray, msgid: np.ndarray
) -> np.ndarray:
    """CRC check of N packets at once (bool (N,)), the vectorized form of ``packet_crc_ok``.

    arr: uint8 buffer; off, length, msgid: int64 (N,) packet start, length and id; signed: bool
    (N,). One numpy pass per byte column, longest first: column c of packet k is byte 1 + c of
    the packet while c < covered (header after the start byte, payload), then the message's
    crc_extra at c == covered. Unknown ids are not checked here (their crc_extra reads 0).
    """
    n = off.size
    ok = np.zeros(n, dtype=bool)
    if n == 0:
        return ok
    covered = length - 1 - CRC_LEN - np.where(signed, SIGNATURE_LEN, 0)
    order = np.argsort(-covered, kind="stable")
    cov = covered[order]
    o = off[order] + 1
    extra = crc_tables().lookup(msgid[order])[1].astype(np.uint32)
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


# --- signatures and datagrams ------------------------------------------------------------------


def strip_signature(packet: Buffer) -> bytes:
    """The unsigned form of a signed v2 packet (flag cleared, CRC recomputed); others unchanged."""
    if not is_signed(packet):
        return bytes(packet)
    extra = crc_extra(header(packet).msg_id)
    if extra is None:
        return bytes(packet)
    body = bytearray(packet[: -(SIGNATURE_LEN + CRC_LEN)])
    body[2] &= ~IFLAG_SIGNED & 0xFF
    return bytes(body) + struct.pack("<H", frame_crc(body, extra))


@dataclass(frozen=True)
class Framed:
    """One piece of a datagram: a framed packet, or a rejected fragment (reason set)."""

    data: bytes
    reason: str | None = None  # None | 'garbage' | 'truncated'


def split_datagram(data: bytes) -> list[Framed]:
    """Cut a datagram into MAVLink v1/v2 packets; garbage runs and truncated tails are marked."""
    out: list[Framed] = []
    i, n = 0, len(data)
    while i < n:
        if data[i] not in MAGICS:
            j = i + 1
            while j < n and data[j] not in MAGICS:
                j += 1
            out.append(Framed(data[i:j], "garbage"))
            i = j
            continue
        total = packet_length(data, i)
        if total is None or i + total > n:
            out.append(Framed(data[i:], "truncated"))
            break
        out.append(Framed(data[i : i + total]))
        i += total
    return out


def payload_bounds(version: int, length: int, signed: bool) -> tuple[int, int]:
    """(start, end) of the payload within a packet of this version, length and signing."""
    if version == 1:
        return V1_HEADER_LEN, length - CRC_LEN
    return V2_HEADER_LEN, length - CRC_LEN - (SIGNATURE_LEN if signed else 0)
