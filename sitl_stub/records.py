"""Records of a stub run: vehicle.tlog, truth.csv and the JSON counters."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from offboard.protocol import tlog


class TlogWriter:
    """vehicle.tlog through the shared writer (``offboard.protocol.tlog.TlogWriter``).

    ``write(unix_us, packet)``; stamps never go backwards, so that readers can rely on their
    order; flushed when the server says so.
    """

    def __init__(self, path: Path) -> None:
        self._w = tlog.TlogWriter(path, flush_s=None, nondecreasing=True)

    def write(self, unix_us: int, packet: bytes) -> None:
        self._w.write_us(unix_us, packet)

    def flush(self) -> None:
        self._w.flush()

    def close(self) -> None:
        self._w.close()


class TruthWriter:
    """truth.csv: a header, then one row per telemetry period."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self._f: TextIO = open(path, "w", encoding="utf-8", newline="")
        self._f.write(",".join(columns) + "\n")

    def write(self, row: list[str]) -> None:
        self._f.write(",".join(row) + "\n")

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


@dataclass
class PeerStats:
    """Counters of one peer (an address that talked to the stub or that it sends to)."""

    datagrams: int = 0  # datagrams received from it
    accepted: int = 0  # messages from it accepted
    rejected: int = 0  # messages and fragments from it rejected
    commands: int = 0  # COMMAND_LONG / COMMAND_INT from it (each answered by one ACK)
    sent: int = 0  # packets sent to it


@dataclass
class Stats:
    """Counters of a run; ``to_json`` gives the --json document."""

    packets_received: int = 0  # framed packets and rejected fragments reaching the vehicle
    packets_accepted: int = 0
    packets_rejected: dict[str, int] = field(default_factory=dict)
    datagrams_received: int = 0
    packets_sent: int = 0
    link_dropped_in: int = 0
    link_dropped_out: int = 0
    link_duplicated_in: int = 0
    link_duplicated_out: int = 0
    lockstep_fallbacks: int = 0
    lockstep_pauses: int = 0  # the clock paused: the controller gone (sitl_stub.clock)
    pack_errors: int = 0
    peers: dict[str, PeerStats] = field(default_factory=dict)

    def peer(self, name: str) -> PeerStats:
        """The counters of peer ``name`` ('udp HOST:PORT'), created on first use."""
        got = self.peers.get(name)
        if got is None:
            got = self.peers[name] = PeerStats()
        return got

    def reject(self, reason: str) -> None:
        self.packets_received += 1
        self.packets_rejected[reason] = self.packets_rejected.get(reason, 0) + 1

    def accept(self) -> None:
        self.packets_received += 1
        self.packets_accepted += 1

    def to_json(self, extra: dict[str, Any]) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "packets_received": self.packets_received,
            "packets_rejected": dict(sorted(self.packets_rejected.items())),
        }
        doc.update(extra)
        doc.update(
            packets_accepted=self.packets_accepted,
            datagrams_received=self.datagrams_received,
            packets_sent=self.packets_sent,
            link_dropped_in=self.link_dropped_in,
            link_dropped_out=self.link_dropped_out,
            link_duplicated_in=self.link_duplicated_in,
            link_duplicated_out=self.link_duplicated_out,
            lockstep_fallbacks=self.lockstep_fallbacks,
            lockstep_pauses=self.lockstep_pauses,
            pack_errors=self.pack_errors,
        )
        if len(self.peers) > 1:  # one peer: the totals above are its counters
            doc["peers"] = {name: vars(p).copy() for name, p in sorted(self.peers.items())}
        return doc


def write_json(path: Path, doc: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)
