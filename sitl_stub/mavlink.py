"""The stub's MAVLink 2 codec: framing of datagrams, signing, packing, signature stripping.

No sockets: bytes in, decoded pymavlink messages (or a rejection reason) out; messages in, wire
bytes (signed when a key is set) plus the unsigned form for the tlog out. pymavlink's parser is
used only to decode one framed packet at a time; signatures are checked here (HMAC before the
replay check, so a forged packet cannot poison a stream's timestamp).
"""

from __future__ import annotations

import hashlib
import os
import struct
import time
from dataclasses import dataclass

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported anywhere in this process

from pymavlink.dialects.v20 import common as mavlink2

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
SIG_LEN = 13
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01, MAVLink signing timestamps count 10 us from it
REPLAY_NEW_STREAM_SLACK = 6_000_000  # 1 minute in 10 us units

_TS = struct.Struct("<Q")


def key_from_passphrase(text: str) -> bytes:
    """Signing key as MAVProxy derives it: SHA-256 of the passphrase."""
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp_now() -> int:
    """Current signing timestamp (10 us units since 2015-01-01) from the wall clock."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


@dataclass(frozen=True)
class Framed:
    """One piece of a datagram: a framed packet, or a rejected fragment (reason set)."""

    data: bytes
    reason: str | None = None


def split_datagram(data: bytes) -> list[Framed]:
    """Cut a datagram into MAVLink v1/v2 packets; garbage runs and truncated tails are marked."""
    out: list[Framed] = []
    i, n = 0, len(data)
    while i < n:
        b = data[i]
        if b not in (MAGIC_V1, MAGIC_V2):
            j = i + 1
            while j < n and data[j] not in (MAGIC_V1, MAGIC_V2):
                j += 1
            out.append(Framed(data[i:j], "garbage"))
            i = j
            continue
        if b == MAGIC_V1:
            if n - i < 8:
                out.append(Framed(data[i:], "truncated"))
                break
            total = 6 + data[i + 1] + 2
        else:
            if n - i < 12:
                out.append(Framed(data[i:], "truncated"))
                break
            total = 10 + data[i + 1] + 2 + (SIG_LEN if data[i + 2] & IFLAG_SIGNED else 0)
        if i + total > n:
            out.append(Framed(data[i:], "truncated"))
            break
        out.append(Framed(data[i : i + total]))
        i += total
    return out


def crc_extra(msg_id: int) -> int | None:
    cls = mavlink2.mavlink_map.get(msg_id)
    return None if cls is None else cls.crc_extra


def _packet_crc(packet_wo_crc: bytes, extra: int) -> int:
    crc = mavlink2.x25crc(bytearray(packet_wo_crc[1:]))
    crc.accumulate(bytearray([extra]))
    return crc.crc


def strip_signature(packet: bytes) -> bytes:
    """The unsigned form of a v2 packet (flag cleared, CRC recomputed); others unchanged."""
    if len(packet) < 12 or packet[0] != MAGIC_V2 or not packet[2] & IFLAG_SIGNED:
        return bytes(packet)
    msg_id = packet[7] | (packet[8] << 8) | (packet[9] << 16)
    extra = crc_extra(msg_id)
    if extra is None:
        return bytes(packet)
    body = bytearray(packet[: -(SIG_LEN + 2)])
    body[2] &= ~IFLAG_SIGNED & 0xFF
    return bytes(body) + struct.pack("<H", _packet_crc(bytes(body), extra))


def _header(packet: bytes) -> tuple[int, int, int, int]:
    """(msg_id, src_system, src_component, incompat_flags) of a framed packet."""
    if packet[0] == MAGIC_V1:
        return packet[5], packet[3], packet[4], 0
    return packet[7] | (packet[8] << 8) | (packet[9] << 16), packet[5], packet[6], packet[2]


class Codec:
    """Packs outgoing messages as (system, component) and decodes incoming packets."""

    def __init__(
        self, system: int = 1, component: int = 1, key: bytes | None = None, link_id: int = 0
    ) -> None:
        self.key = key
        self._tx = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
        self._rx = mavlink2.MAVLink(None)
        self._stream_ts: dict[tuple[int, int, int], int] = {}
        if key is not None:
            if len(key) != 32:
                raise ValueError("a MAVLink signing key is 32 bytes")
            self._tx.signing.secret_key = key
            self._tx.signing.sign_outgoing = True
            self._tx.signing.link_id = link_id
            self._tx.signing.timestamp = signing_timestamp_now()

    def pack(self, msg: mavlink2.MAVLink_message) -> tuple[bytes, bytes]:
        """-> (wire bytes, unsigned bytes for the records)."""
        if self.key is not None:  # keep the signing clock near the wall clock, monotonic
            s = self._tx.signing
            s.timestamp = max(s.timestamp, signing_timestamp_now())
        wire = bytes(msg.pack(self._tx))
        return wire, (strip_signature(wire) if self.key is not None else wire)

    def signature_ok(self, packet: bytes) -> bool:
        """HMAC check only (no replay state): for peeking at a packet before it is processed."""
        if self.key is None:
            return True
        if packet[0] != MAGIC_V2 or not packet[2] & IFLAG_SIGNED:
            return False
        return hashlib.sha256(self.key + packet[:-6]).digest()[:6] == packet[-6:]

    def decode(self, packet: bytes) -> tuple[mavlink2.MAVLink_message | None, str | None]:
        """A framed packet -> (message, None) or (None, reason). Never raises."""
        try:
            msg_id, src_sys, src_comp, iflags = _header(packet)
            if iflags & ~IFLAG_SIGNED:
                return None, "bad_header"
            if msg_id not in mavlink2.mavlink_map:
                return None, "unknown_message"
            try:
                msg = self._rx.decode(bytearray(packet))
            except mavlink2.MAVError as exc:
                text = str(exc)
                return None, ("bad_crc" if "CRC" in text else "bad_packet")
            if self.key is not None:
                reason = self._check_signature(packet, src_sys, src_comp)
                if reason is not None:
                    return None, reason
            return msg, None
        except Exception:  # a decoder bug must not take the vehicle down
            return None, "decode_error"

    def _check_signature(self, packet: bytes, src_sys: int, src_comp: int) -> str | None:
        if packet[0] != MAGIC_V2 or not packet[2] & IFLAG_SIGNED:
            return "unsigned"
        if hashlib.sha256(self.key + packet[:-6]).digest()[:6] != packet[-6:]:
            return "bad_signature"
        link_id = packet[-13]
        ts = _TS.unpack(packet[-12:-6] + b"\0\0")[0]
        stream = (link_id, src_sys, src_comp)
        last = self._stream_ts.get(stream)
        if last is not None and ts <= last:
            return "replayed"
        if last is None and ts + REPLAY_NEW_STREAM_SLACK < self._tx.signing.timestamp:
            return "replayed"
        self._stream_ts[stream] = ts
        self._tx.signing.timestamp = max(self._tx.signing.timestamp, ts)
        return None
