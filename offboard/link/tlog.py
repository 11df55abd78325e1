"""tlog files: records of an 8-byte big-endian microsecond Unix timestamp and one raw packet.

The writer records both directions in arrival/sending order (pymavlink's
``mavutil.mavlink_connection(path)`` and mavlogdump read it back; messages carry
``_timestamp``). The reader splits records by the packets' own lengths (MAVLink 1 and 2, signed
or not), resynchronizes after garbage and tolerates a truncated last record; it is what
``offboard replay`` builds on.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_TS = struct.Struct(">Q")
V1, V2 = 0xFE, 0xFD
_SIGNATURE_LEN = 13


class TlogWriter:
    """Append packets to a tlog; flushes at most every ``flush_s`` seconds and on close."""

    def __init__(self, path: str | Path, flush_s: float = 0.25) -> None:
        self.path = Path(path)
        self._f: BinaryIO | None = open(self.path, "wb")
        self.flush_s = flush_s
        self._last_flush = time.monotonic()
        self.records = 0

    def write(self, packet: bytes | bytearray, t_unix_s: float | None = None) -> None:
        """One record; the timestamp defaults to now (wall clock, as tlogs do)."""
        if self._f is None or not packet:
            return
        t = time.time() if t_unix_s is None else t_unix_s
        self._f.write(_TS.pack(max(0, int(t * 1e6))) + bytes(packet))
        self.records += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_s:
            self._f.flush()
            self._last_flush = now

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def packet_length(data: bytes | bytearray | memoryview, i: int) -> int | None:
    """Length of the MAVLink packet starting at data[i] from its header, or None if unknown."""
    if i >= len(data):
        return None
    magic = data[i]
    if magic == V1:
        return 8 + data[i + 1] if i + 1 < len(data) else None
    if magic == V2:
        if i + 2 >= len(data):
            return None
        sig = _SIGNATURE_LEN if data[i + 2] & 1 else 0
        return 12 + data[i + 1] + sig
    return None


@dataclass(frozen=True)
class Record:
    """One tlog record: timestamp (µs since the Unix epoch) and the raw packet bytes."""

    t_us: int
    packet: bytes

    @property
    def t_s(self) -> float:
        return self.t_us / 1e6


@dataclass
class ScanStats:
    records: int = 0
    garbage_bytes: int = 0  # bytes skipped to find the next record
    truncated: bool = False  # the last record was cut short


def iter_records(data: bytes, stats: ScanStats | None = None) -> Iterator[Record]:
    """Split tlog bytes into records; garbage is skipped byte by byte until a record fits.

    A record is accepted when its 8-byte timestamp is followed by a MAVLink start byte and the
    packet length from its header fits in the data; the check of the packet itself (CRC) is
    left to the decoder.
    """
    st = stats if stats is not None else ScanStats()
    i, n = 0, len(data)
    while i + 8 < n:
        length = packet_length(data, i + 8)
        if length is None:
            i += 1
            st.garbage_bytes += 1
            continue
        end = i + 8 + length
        if end > n:
            st.truncated = True
            st.garbage_bytes += n - i
            return
        st.records += 1
        yield Record(_TS.unpack_from(data, i)[0], bytes(data[i + 8 : end]))
        i = end
    if i < n:
        st.garbage_bytes += n - i
        st.truncated = st.truncated or n - i > 0


def decoder() -> Any:
    """A socket-less pymavlink parser that accepts MAVLink 1 and 2, signed or not."""
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    return mav


def iter_messages(path: str | Path, stats: ScanStats | None = None) -> Iterator[tuple[float, Any]]:
    """(Unix time s, decoded message) for every record of a tlog; undecodable ones skipped.

    Messages are pymavlink message objects (``get_type()``, ``get_srcSystem()``, fields);
    a packet that does not decode (bad CRC, unknown id) comes back as type 'BAD_DATA' only if
    the caller wants to count it: see ``iter_records`` and ``decoder`` for the raw route.
    """
    data = Path(path).read_bytes()
    mav = decoder()
    for rec in iter_records(data, stats):
        try:
            msgs = mav.parse_buffer(rec.packet) or []
        except Exception:
            continue
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                yield rec.t_s, m


@dataclass
class FlightSample:
    """One telemetry sample of a flight log, with what ``offboard fly`` did with it.

    controlled: the controller ran on it (a type_mask-128 SET_ATTITUDE_TARGET from us with its
    time_boot_ms followed it while the vehicle was armed in offboard); recorded: that command as
    it went out (float32 fields), else None.
    """

    t_unix_s: float
    obs: Any  # offboard.interfaces.Observation
    control_active: bool
    controlled: bool = False
    recorded: Any | None = None  # offboard.interfaces.Command


def read_flight(
    path: str | Path,
    own_system: int | None = None,
    own_component: int | None = None,
    system_id: int | None = None,
) -> list[FlightSample]:
    """The telemetry samples of a tlog, each paired with our command that answered it
    (``pair_samples`` over the file's messages)."""
    from offboard.link import convert

    own = (
        own_system if own_system is not None else convert.OWN_SYSTEM_ID,
        own_component if own_component is not None else convert.OWN_COMPONENT_ID,
    )
    return pair_samples(iter_messages(path), own, system_id)[0]


def pair_samples(
    messages: Iterable[tuple[float, Any]],
    own: tuple[int, int],
    system_id: int | None = None,
    on_own: Callable[[Any], None] | None = None,
) -> tuple[list[FlightSample], Any]:
    """Telemetry samples of a message sequence paired with our commands; -> (samples, assembler).

    Messages from the autopilot go through the same TelemetryAssembler as in ``offboard fly``;
    packets from us (``own`` = (system, component)) are the sent commands, each also handed to
    ``on_own``. A sample is ``controlled`` when the first such command after it with its
    time_boot_ms has type_mask 128 and the vehicle was armed in offboard at the time. Samples fly
    skipped (it was behind) have no command and are not controlled, so feeding the controlled
    ones to the same controller in order reproduces the recorded commands.
    """
    from offboard.link import convert
    from offboard.link.telemetry import TelemetryAssembler

    asm = TelemetryAssembler(system_id)
    samples: list[FlightSample] = []
    open_by_ms: dict[int, FlightSample] = {}
    for t, msg in messages:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == own:
            if on_own is not None:
                on_own(msg)
            if msg.get_type() == "SET_ATTITUDE_TARGET":
                s = open_by_ms.pop(msg.time_boot_ms, None)
                if s is not None and s.control_active:
                    cmd = convert.command_from_attitude_target(msg)
                    if cmd is not None:
                        s.controlled, s.recorded = True, cmd
            continue
        obs = asm.feed(msg)
        if obs is not None:
            s = FlightSample(t, obs, asm.control_active)
            samples.append(s)
            open_by_ms[asm.last_position.time_boot_ms] = s
    return samples, asm
