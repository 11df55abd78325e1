"""tlog files of a flight: reading them back as messages and pairing samples with commands.

The file format, its writer and its reader are ``offboard.protocol.tlog`` (``TlogWriter``,
``Record`` and ``packet_length`` are importable from here too). The writer records both
directions in arrival/sending order (pymavlink's ``mavutil.mavlink_connection(path)`` and
mavlogdump read it back; messages carry ``_timestamp``); the reader resynchronizes after
garbage and tolerates a truncated last record.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offboard.protocol import tlog as tlog_format
from offboard.protocol.dialect import mavlink
from offboard.protocol.framing import packet_length as packet_length
from offboard.protocol.tlog import Record as Record
from offboard.protocol.tlog import TlogWriter as TlogWriter


@dataclass
class ScanStats:
    records: int = 0
    garbage_bytes: int = 0  # bytes skipped to find the next record
    truncated: bool = False  # the last record was cut short


def iter_records(data: bytes, stats: ScanStats | None = None) -> Iterator[Record]:
    """Split tlog bytes into records (``offboard.protocol.tlog.walk_records``'s rule).

    The check of the packets' contents beyond what the walk needs is left to the decoder.
    """
    walk = tlog_format.walk_records(data)
    if stats is not None:
        stats.records += len(walk.offsets)
        stats.garbage_bytes += walk.garbage_bytes
        stats.truncated = stats.truncated or walk.truncated_bytes > 0
    yield from tlog_format.iter_records(data, walk)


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
    from offboard import resources

    data = resources.read_tlog_input(path, decode=True)  # a regular file within the limit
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
            assert asm.last_position is not None  # set with every observation
            open_by_ms[asm.last_position.time_boot_ms] = s
    return samples, asm
