"""Who a listening (udpin) link sends to: the vehicle once it is known, nobody else.

pymavlink's udpin adds every sender to the set that receives our stream, forever. Here:

- Before the vehicle is known, a sender of at least one genuine packet (it decoded; signed with
  our key when signing is on) is a *candidate*: up to ``max_candidates`` of them, the least
  recently heard dropped first, each forgotten after ``candidate_timeout_s`` of silence. Our
  heartbeats go to the candidates (so a vehicle that waits to be talked to hears us).
- ``bind(source)`` names the vehicle as (sysid, compid): its address is the one its last
  genuine packet came from. From then on we send to that address only; the candidates are
  dropped and new senders are only counted (``strangers``).
- A genuine packet from the vehicle's (sysid, compid) from another address moves it there
  (``moves`` counts them; the adapter warns once).

No sockets and no clock of its own: addresses are (host, port), times are monotonic seconds
passed in. Memory is bounded whatever arrives: ``max_candidates`` + ``max_sources`` entries.
"""

from __future__ import annotations

from collections.abc import Iterable

Address = tuple[str, int]
Source = tuple[int, int]  # (sysid, compid)

MAX_CANDIDATES = 8
CANDIDATE_TIMEOUT_S = 10.0
MAX_SOURCES = 64


class PeerTable:
    """The send targets of one udpin socket (see the module docstring)."""

    def __init__(
        self,
        max_candidates: int = MAX_CANDIDATES,
        candidate_timeout_s: float = CANDIDATE_TIMEOUT_S,
        max_sources: int = MAX_SOURCES,
    ) -> None:
        self.max_candidates = max_candidates
        self.candidate_timeout_s = candidate_timeout_s
        self.max_sources = max_sources
        self.vehicle: Address | None = None
        self.vehicle_source: Source | None = None
        self.moves = 0
        self.strangers = 0  # datagrams from other addresses after the vehicle was bound
        self._candidates: dict[Address, float] = {}  # least recently heard first -> when
        self._sources: dict[Source, Address] = {}  # where each (sysid, compid) last came from

    def __len__(self) -> int:
        """Entries held (candidates and known sources): bounded by the two maxima."""
        return len(self._candidates) + len(self._sources)

    def heard(self, addr: Address, sources: Iterable[Source], now: float) -> Address | None:
        """A datagram from addr; sources: the (sysid, compid) of its genuine packets.

        Returns the vehicle's previous address when this datagram moved it, else None.
        """
        srcs = list(sources)
        if self.vehicle is not None:
            if addr == self.vehicle:
                return None
            if self.vehicle_source in srcs:
                old, self.vehicle = self.vehicle, addr
                self.moves += 1
                self._remember(self.vehicle_source, addr)
                return old
            self.strangers += 1
            return None
        if not srcs:
            return None
        for s in srcs:
            self._remember(s, addr)
        self._candidates.pop(addr, None)
        self._candidates[addr] = now
        while len(self._candidates) > self.max_candidates:
            self._candidates.pop(next(iter(self._candidates)))
        return None

    def bind(self, source: Source) -> Address | None:
        """The vehicle is source: send only to where it last sent from. -> that address, or None
        (unbound: nothing genuine came from it yet). Binding again is a no-op."""
        if self.vehicle is not None:
            return self.vehicle
        addr = self._sources.get(source)
        if addr is None:
            return None
        self.vehicle, self.vehicle_source = addr, source
        self._candidates.clear()
        self._sources.clear()
        return addr

    def targets(self, now: float) -> list[Address]:
        """Where to send now: the vehicle, or the candidates heard within the timeout."""
        if self.vehicle is not None:
            return [self.vehicle]
        for addr, seen in list(self._candidates.items()):
            if now - seen > self.candidate_timeout_s:
                del self._candidates[addr]
        return list(self._candidates)

    def _remember(self, source: Source, addr: Address) -> None:
        self._sources.pop(source, None)
        self._sources[source] = addr
        while len(self._sources) > self.max_sources:
            self._sources.pop(next(iter(self._sources)))
