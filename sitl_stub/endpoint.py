"""One UDP endpoint of the stub (live vehicle and ``--replay``): socket, peers, poll, send.

URLs follow the grammar shared with ``offboard fly`` (``offboard.protocol.url``), UDP forms only.
``udpin:HOST:PORT`` (or ``udp:``, ``udp://``, bare ``HOST:PORT``) binds HOST:PORT and answers
whoever talks to it: up to ``MAX_PEERS`` recent peers, each forgotten after
``peer_timeout_s`` of silence.
``udpout:HOST:PORT`` binds an ephemeral port and sends to HOST:PORT.
Wall times are monotonic seconds.
"""

from __future__ import annotations

import select
import socket
import time

from offboard.protocol import url as url_grammar

MAX_PEERS = 8  # udpin: answer up to this many recent peers (a GCS and an offboard program)
PEER_TIMEOUT_S = 10.0
MAX_DATAGRAMS_PER_POLL = 1000

Address = tuple[str, int]


class ConnectError(ValueError):
    """A --connect URL that cannot be used."""


def parse_connect(url: str) -> tuple[str, str, int]:
    """A URL of the shared grammar (``offboard.protocol.url``) -> (kind, host, port).

    kind is 'udpin' (listen: ``udpin:``, ``udp:``, ``udp://``, ``udpin://``, bare HOST:PORT) or
    'udpout' (``udpout:``, ``udpout://``); the stub speaks UDP only, so TCP and serial URLs are
    a ConnectError, as is anything outside the grammar.
    """
    try:
        ep = url_grammar.parse(url)
    except url_grammar.UrlError as exc:
        raise ConnectError(str(exc)) from None
    if ep.kind not in (url_grammar.UDP_IN, url_grammar.UDP_OUT):
        raise ConnectError(
            f"sitl-stub speaks UDP only, not {url!r} (use udpin:HOST:PORT or udpout:HOST:PORT)"
        )
    return ep.kind, ep.host, ep.port


class UdpEndpoint:
    """A non-blocking UDP socket from a --connect URL, and the peers it sends to.

    peer_timeout_s: a udpin peer silent for longer is no longer sent to (inf: never).
    receive_buffer_bytes: SO_RCVBUF to ask for (None: the system default).
    """

    def __init__(
        self,
        connect: str,
        peer_timeout_s: float = PEER_TIMEOUT_S,
        receive_buffer_bytes: int | None = None,
    ) -> None:
        kind, host, port = parse_connect(connect)
        self.kind = kind
        self.peer_timeout_s = peer_timeout_s
        try:
            infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise ConnectError(f"cannot resolve {host!r}: {exc}") from None
        addr = infos[0][4]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if receive_buffer_bytes is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
            except OSError:
                pass
        try:
            if kind == "udpin":
                self.sock.bind(addr)
                self.peer: Address | None = None
            else:
                self.sock.bind(("0.0.0.0", 0))
                self.peer = (str(addr[0]), int(addr[1]))
        except OSError as exc:
            self.sock.close()
            raise ConnectError(f"cannot bind {connect}: {exc}") from None
        self.sock.setblocking(False)
        self.local_address: Address = self.sock.getsockname()
        self._seen: dict[Address, float] = {}  # udpin peers, oldest first -> last heard

    def describe(self) -> str:
        """Where it listens or sends, e.g. 'listening on udp 127.0.0.1:14540'."""
        host, port = self.local_address
        if self.kind == "udpin":
            return f"listening on udp {host}:{port}"
        assert self.peer is not None
        return f"sending to udp {self.peer[0]}:{self.peer[1]} from udp {host}:{port}"

    def heard_from(self, addr: Address) -> None:
        """udpin: remember a peer that talked to us (the latest becomes ``peer``)."""
        if self.kind != "udpin":
            return
        self._seen.pop(addr, None)
        self._seen[addr] = time.monotonic()
        while len(self._seen) > MAX_PEERS:
            self._seen.pop(next(iter(self._seen)))
        self.peer = addr

    def peers(self) -> list[Address]:
        """Where to send: the udpout peer, or every udpin peer heard from recently."""
        if self.kind == "udpout":
            return [self.peer] if self.peer is not None else []
        now = time.monotonic()
        return [a for a, seen in self._seen.items() if now - seen <= self.peer_timeout_s]

    def poll(self, timeout: float) -> list[tuple[bytes, Address]]:
        """Wait up to timeout s for datagrams -> [(data, sender)], in arrival order."""
        got: list[tuple[bytes, Address]] = []
        try:
            ready, _, _ = select.select([self.sock], [], [], timeout)
        except (OSError, ValueError):
            return got
        if not ready:
            return got
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # e.g. ECONNREFUSED reported for an earlier send to a closed port
                continue
            got.append((data, addr))
        return got

    def send(self, data: bytes) -> int:
        """data to every peer -> how many it went to (UDP: a send that fails is lost)."""
        return sum(self.send_to(data, peer) for peer in self.peers())

    def send_to(self, data: bytes, addr: Address) -> bool:
        """data to one address -> sent."""
        try:
            self.sock.sendto(data, addr)
        except OSError:
            return False  # nobody listening (ICMP port unreachable) or a full buffer
        return True

    def close(self) -> None:
        self.sock.close()


def poll_all(endpoints: list[UdpEndpoint], timeout: float) -> list[tuple[int, bytes, Address]]:
    """Wait up to timeout s on all endpoints -> [(endpoint index, data, sender)]."""
    socks = {ep.sock.fileno(): i for i, ep in enumerate(endpoints)}
    try:
        ready, _, _ = select.select(list(socks), [], [], timeout)
    except (OSError, ValueError):
        return []
    got: list[tuple[int, bytes, Address]] = []
    for fd in ready:
        i = socks[fd]
        got.extend((i, data, addr) for data, addr in endpoints[i].poll(0.0))
    return got
