"""MAVLink 2 signing facts: the key from a passphrase, the signature's fields and its check.

A signed packet ends with 13 bytes: link_id (1), timestamp (6, little-endian, 10 µs units since
2015-01-01 UTC), signature (6) = the first 6 bytes of SHA-256(key + packet up to the signature).
"""

from __future__ import annotations

import hashlib
import time

from offboard.protocol.framing import SIGNATURE_LEN

EPOCH_UNIX_S = 1420070400  # 2015-01-01
KEY_LEN = 32


def key_from_passphrase(text: str) -> bytes:
    """The 32-byte signing key as MAVProxy derives it: SHA-256 of the passphrase (UTF-8)."""
    return hashlib.sha256(text.encode("utf-8")).digest()


def timestamp_now() -> int:
    """The signing timestamp (10 µs units since 2015-01-01) of the wall clock now."""
    return int((time.time() - EPOCH_UNIX_S) * 100_000)


def signature_matches(key: bytes, packet: bytes) -> bool:
    """Is the last 6 bytes of a signed packet its signature under ``key`` (HMAC only)?"""
    return hashlib.sha256(key + packet[:-6]).digest()[:6] == packet[-6:]


def link_id(packet: bytes) -> int:
    """The link id of a signed packet."""
    return packet[-SIGNATURE_LEN]


def timestamp(packet: bytes) -> int:
    """The signing timestamp of a signed packet (10 µs units since 2015-01-01)."""
    return int.from_bytes(packet[-12:-6], "little")
