"""The tlog file format: records of an 8-byte big-endian Unix-microsecond stamp and one packet.

The one writer (``TlogWriter``), the one reader (``walk_records`` / ``iter_records``:
resynchronizes after garbage, reports a record cut short at the end) and the one rule for which
system of a tlog is the autopilot to use (``choose_autopilot``). MAVProxy puts its link number in
the low 2 bits of the stamp; that is 3 µs at most and is ignored here.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

from offboard.protocol import framing

STAMP = struct.Struct(">Q")
STAMP_LEN = STAMP.size  # 8
MAX_STAMP_JUMP_US = 86_400 * 10**6
"""A record after garbage must be stamped within a day of the last good one."""
FLUSH_S = 0.04
"""Default for how long a written record may wait in the buffer (s): a kill -9 loses less than
50 ms of records when writes or ``poll`` calls come at least every 10 ms."""


class TlogWriter:
    """Append records to a tlog.

    flush_s: the oldest unflushed record is handed to the OS (``flush``, no fsync: it survives
    a killed process, not a power cut) at the first ``write`` or ``poll`` at least flush_s
    (s, ``clock``) after it was written, and on close; None = only when ``flush`` is called.
    So the records a kill -9 loses span at most flush_s plus the gap between two calls.
    nondecreasing: a stamp older than the last one is written as the last one, so that readers
    can rely on their order. clock: monotonic seconds (injectable for tests).
    """

    def __init__(
        self,
        path: str | Path,
        flush_s: float | None = FLUSH_S,
        nondecreasing: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = Path(path)
        self._f: BinaryIO | None = open(self.path, "wb")
        self.flush_s = flush_s
        self.nondecreasing = nondecreasing
        self.clock = clock
        self._dirty_since: float | None = None  # when the oldest unflushed record was written
        self._last_us = 0
        self.records = 0
        self.flushes = 0

    def write(self, packet: bytes | bytearray, t_unix_s: float | None = None) -> None:
        """One record stamped t_unix_s (s; default now, wall clock, as tlogs do); empty skipped."""
        if self._f is None or not packet:
            return
        t = time.time() if t_unix_s is None else t_unix_s
        self.write_us(max(0, int(t * 1e6)), packet)

    def write_us(self, t_unix_us: int, packet: bytes | bytearray) -> None:
        """One record stamped t_unix_us (µs since the Unix epoch)."""
        if self._f is None:
            return
        t_us = int(t_unix_us)
        if self.nondecreasing:
            t_us = self._last_us = max(self._last_us, t_us)
        self._f.write(STAMP.pack(t_us) + bytes(packet))
        self.records += 1
        if self.flush_s is not None:
            now = self.clock()
            if self._dirty_since is None:
                self._dirty_since = now
            elif now - self._dirty_since >= self.flush_s:
                self.flush()

    def poll(self) -> None:
        """Flush when the oldest unflushed record has waited flush_s (call when idle)."""
        since = self._dirty_since
        if since is not None and self.flush_s is not None and self.clock() - since >= self.flush_s:
            self.flush()

    @property
    def unflushed(self) -> bool:
        """Records written since the last flush."""
        return self._dirty_since is not None

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()
            self.flushes += 1
        self._dirty_since = None

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Record(NamedTuple):
    """One tlog record: stamp (µs since the Unix epoch) and the raw packet bytes."""

    t_us: int
    packet: bytes

    @property
    def t_s(self) -> float:
        return self.t_us / 1e6


@dataclass
class RecordWalk:
    """Where the records of tlog bytes are: packet offsets and lengths, and what was skipped."""

    offsets: list[int]  # start byte of each packet in the data
    lengths: list[int]  # packet length, signature included
    garbage_bytes: int = 0  # skipped to find the next record
    garbage_runs: int = 0  # separate stretches of skipped bytes
    truncated_bytes: int = 0  # a last record cut short


def walk_records(data: bytes) -> RecordWalk:
    """Split tlog bytes into records (pure; never raises).

    A record is accepted when its start byte and length fit and either the record after it
    lines up (starts with a MAVLink start byte, or the file ends) with its stamp within
    MAX_STAMP_JUMP_US of the last good one, or its own CRC is right; after garbage
    (resynchronizing) the stamp must fit in both cases. Garbage is skipped byte by byte.
    Only start bytes and lengths are read unless a check needs the CRC.
    """
    n = len(data)
    walk = RecordWalk([], [])
    add_off, add_len = walk.offsets.append, walk.lengths.append
    packet_length, crc_ok = framing.packet_length, framing.packet_crc_ok
    v1, v2 = framing.V1_MAGIC, framing.V2_MAGIC
    i = 0
    in_sync = True
    last_ts = -1
    while i + STAMP_LEN < n:
        j = i + STAMP_LEN
        length = packet_length(data, j)
        if length is not None and j + length <= n:
            end = j + length
            ts = int.from_bytes(data[i:j], "big")
            near = last_ts < 0 or abs(ts - last_ts) <= MAX_STAMP_JUMP_US
            nxt = end + STAMP_LEN
            lines_up = nxt >= n or data[nxt] == v2 or data[nxt] == v1  # the next record starts
            if in_sync:
                ok = (near and lines_up) or crc_ok(data[j:end])
            else:  # followed by garbage, its CRC must be right too
                ok = near and (lines_up or crc_ok(data[j:end]))
            if ok:
                in_sync = True
                last_ts = ts
                add_off(j)
                add_len(length)
                i = end
                continue
        elif in_sync and (length is not None or data[j] in framing.MAGICS):
            walk.truncated_bytes = n - i  # a start byte whose packet runs past the end
            return walk
        if in_sync:
            in_sync = False
            walk.garbage_runs += 1
        walk.garbage_bytes += 1
        i += 1
    tail = n - i
    if tail > 0:
        if in_sync and walk.offsets and i == walk.offsets[-1] + walk.lengths[-1]:
            walk.truncated_bytes = tail  # a record's stamp cut short
        else:
            walk.garbage_bytes += tail
            if in_sync:
                walk.garbage_runs += 1
    return walk


def iter_records(data: bytes, walk: RecordWalk | None = None) -> Iterator[Record]:
    """The records of tlog bytes, in file order (``walk_records``'s rule, or a walk of them)."""
    walk = walk_records(data) if walk is None else walk
    for off, length in zip(walk.offsets, walk.lengths, strict=True):
        yield Record(STAMP.unpack_from(data, off - STAMP_LEN)[0], data[off : off + length])


def read_records(path: str | Path) -> Iterator[Record]:
    """The records of a tlog file: a regular file within the memory limit to scan it
    (``offboard.resources.read_tlog_input``; InputFileError, one line, otherwise)."""
    from offboard import resources

    return iter_records(resources.read_tlog_input(path))


# --- which system is the autopilot -----------------------------------------------------------


@dataclass
class AutopilotInfo:
    """A system that sent an autopilot HEARTBEAT (``ids.is_autopilot``) from component 1."""

    system_id: int
    autopilot: int  # MAV_AUTOPILOT
    vehicle_type: int  # MAV_TYPE
    position_samples: int  # LOCAL_POSITION_NED records from (system_id, 1) that decode
    first_heartbeat: int  # record index


def choose_autopilot(
    autopilots: Sequence[AutopilotInfo], system_id: int | None = None
) -> AutopilotInfo | None:
    """The autopilot of a tlog to use: the one with ``system_id`` when given (None if absent),
    else the first (by first HEARTBEAT) that sends LOCAL_POSITION_NED, else the first one."""
    if system_id is not None:
        return next((a for a in autopilots if a.system_id == system_id), None)
    with_pos = (a for a in autopilots if a.position_samples)
    return next(with_pos, autopilots[0] if autopilots else None)
