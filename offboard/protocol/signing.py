"""MAVLink 2 signing: the key from a passphrase, the signature's fields, and the one check.

A signed packet ends with 13 bytes: link_id (1), timestamp (6, little-endian, 10 µs units since
2015-01-01 UTC), signature (6) = the first 6 bytes of SHA-256(key + packet up to the signature).

``StreamVerifier`` is the receiving side's check, used by the controller
(``offboard.link.connection``) and the stub (``sitl_stub.mavlink``), whatever pymavlink version
is installed. The spec's rules, in this order: the packet must be signed; its signature must
match our key (checked first, so a forged packet changes nothing); per stream (link id, sysid,
compid) a timestamp must be newer than the stream's last accepted one (replays and reordered
packets are rejected); a stream not seen before must be at most one minute behind our local
timestamp, which is the newest of our own clock and every accepted timestamp. Only an accepted
packet advances its stream and the local timestamp.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from enum import StrEnum

from offboard.protocol.framing import IFLAG_SIGNED, SIGNATURE_LEN, V2_MAGIC, V2_MIN_LEN

EPOCH_UNIX_S = 1420070400  # 2015-01-01
KEY_LEN = 32
NEW_STREAM_SLACK = 6_000_000  # 1 minute in 10 µs units
MAX_TIMESTAMP = 2**48 - 1
MAX_STREAMS = 4096  # accepted streams remembered (only a key holder can create one)

Stream = tuple[int, int, int]  # (link_id, sysid, compid)


def key_from_passphrase(text: str) -> bytes:
    """The 32-byte signing key as MAVProxy derives it: SHA-256 of the passphrase (UTF-8)."""
    return hashlib.sha256(text.encode("utf-8")).digest()


def timestamp_now() -> int:
    """The signing timestamp (10 µs units since 2015-01-01) of the wall clock now."""
    return int((time.time() - EPOCH_UNIX_S) * 100_000)


def signature_of(key: bytes, signed_part: bytes | bytearray) -> bytes:
    """The 6-byte signature of a packet's bytes up to (without) the signature."""
    return hashlib.sha256(bytes(key) + bytes(signed_part)).digest()[:6]


def signature_matches(key: bytes, packet: bytes | bytearray) -> bool:
    """Is the last 6 bytes of a signed packet its signature under ``key`` (HMAC only)?"""
    return signature_of(key, packet[:-6]) == bytes(packet[-6:])


def is_signed(packet: bytes | bytearray) -> bool:
    """A MAVLink 2 packet with the signed flag and room for the 13-byte trailer."""
    return (
        len(packet) >= V2_MIN_LEN + SIGNATURE_LEN
        and packet[0] == V2_MAGIC
        and bool(packet[2] & IFLAG_SIGNED)
    )


def link_id(packet: bytes | bytearray) -> int:
    """The link id of a signed packet."""
    return packet[-SIGNATURE_LEN]


def timestamp(packet: bytes | bytearray) -> int:
    """The signing timestamp of a signed packet (10 µs units since 2015-01-01)."""
    return int.from_bytes(packet[-12:-6], "little")


class Verdict(StrEnum):
    """What the check said of one packet (the values are the stub's rejection reasons)."""

    OK = "ok"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"  # forged, or signed with another key
    REPLAYED = "replayed"  # our key, but not newer than its stream (a replay, reordered)
    TOO_OLD = "replayed_new_stream"  # our key, a new stream more than a minute behind


class StreamVerifier:
    """The receiving side of MAVLink 2 signing for one key.

    clock: our own signing timestamp now (10 µs units since 2015-01-01; default the wall
    clock). ``local_timestamp()`` is the newest of it and every accepted timestamp.
    Counts every verdict in ``counts``; ``last`` is the verdict of the latest check.
    """

    def __init__(
        self,
        key: bytes,
        clock: Callable[[], int] = timestamp_now,
        max_streams: int = MAX_STREAMS,
    ) -> None:
        if len(key) != KEY_LEN:
            raise ValueError("a MAVLink signing key is 32 bytes")
        self.key = bytes(key)
        self.clock = clock
        self.max_streams = max_streams
        self.newest = 0  # the newest accepted timestamp
        self.last: Verdict | None = None
        self.counts: dict[Verdict, int] = {v: 0 for v in Verdict}
        self._streams: dict[Stream, int] = {}  # least recently accepted first

    def local_timestamp(self) -> int:
        return max(self.clock(), self.newest)

    def stream_timestamp(self, stream: Stream) -> int | None:
        """The last accepted timestamp of (link_id, sysid, compid), None if not seen."""
        return self._streams.get(stream)

    @property
    def streams(self) -> int:
        return len(self._streams)

    def check(self, packet: bytes | bytearray, src_sys: int, src_comp: int) -> Verdict:
        """Judge one framed packet from (src_sys, src_comp); state changes only when OK."""
        verdict = self._judge(packet, src_sys, src_comp)
        self.last = verdict
        self.counts[verdict] += 1
        return verdict

    def _judge(self, packet: bytes | bytearray, src_sys: int, src_comp: int) -> Verdict:
        if not is_signed(packet):
            return Verdict.UNSIGNED
        if not signature_matches(self.key, packet):
            return Verdict.BAD_SIGNATURE
        ts = timestamp(packet)
        stream = (link_id(packet), src_sys, src_comp)
        last = self._streams.get(stream)
        if last is not None:
            if ts <= last:
                return Verdict.REPLAYED
            del self._streams[stream]  # re-inserted below as the most recent
        elif ts + NEW_STREAM_SLACK < self.local_timestamp():
            return Verdict.TOO_OLD
        self._streams[stream] = ts
        while len(self._streams) > self.max_streams:
            self._streams.pop(next(iter(self._streams)))
        self.newest = max(self.newest, ts)
        return Verdict.OK
