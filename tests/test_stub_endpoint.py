"""The stub's UDP endpoint (sitl_stub.endpoint): --connect URLs, peers, poll and send."""

from __future__ import annotations

import time
import types

import pytest

from sitl_stub import endpoint as ep
from sitl_stub.endpoint import MAX_PEERS, ConnectError, UdpEndpoint, parse_connect


def test_parse_connect() -> None:
    assert parse_connect("udpin:127.0.0.1:14540") == ("udpin", "127.0.0.1", 14540)
    assert parse_connect("udp:0.0.0.0:0") == ("udpin", "0.0.0.0", 0)
    assert parse_connect("udpout:localhost:14550") == ("udpout", "localhost", 14550)
    for bad in ("tcp:1.2.3.4:5", "udpin", "udpin:1234", "udpin:h:x", "udpin:h:70000", "udpout:h:0"):
        with pytest.raises(ConnectError):
            parse_connect(bad)


def test_udpin_and_udpout_talk_over_loopback() -> None:
    server = UdpEndpoint("udpin:127.0.0.1:0")
    client = UdpEndpoint(f"udpout:127.0.0.1:{server.local_address[1]}")
    try:
        assert server.describe() == f"listening on udp 127.0.0.1:{server.local_address[1]}"
        assert client.describe().startswith(f"sending to udp 127.0.0.1:{server.local_address[1]}")
        assert server.peers() == [] and server.send(b"nobody") == 0
        assert client.send(b"one") == 1 and client.send(b"two") == 1
        got: list[tuple[bytes, tuple[str, int]]] = []
        end = time.monotonic() + 2.0
        while len(got) < 2 and time.monotonic() < end:
            got += server.poll(0.5)
        assert [d for d, _ in got] == [b"one", b"two"]
        sender = got[0][1]
        assert sender == ("127.0.0.1", client.local_address[1])  # udpout binds 0.0.0.0
        server.heard_from(sender)
        assert server.peer == sender and server.peers() == [sender]
        assert server.send(b"back") == 1
        assert client.poll(2.0) == [(b"back", server.local_address)]
        assert client.poll(0.0) == []
    finally:
        server.close()
        client.close()


def test_udpin_peers_are_capped_and_time_out(monkeypatch: pytest.MonkeyPatch) -> None:
    now = [100.0]
    monkeypatch.setattr(ep, "time", types.SimpleNamespace(monotonic=lambda: now[0]))
    e = UdpEndpoint("udpin:127.0.0.1:0", peer_timeout_s=10.0)
    try:
        addrs = [("127.0.0.1", 40000 + k) for k in range(MAX_PEERS + 2)]
        for a in addrs:
            e.heard_from(a)
        assert e.peers() == addrs[2:] and e.peer == addrs[-1]  # the oldest forgotten
        e.heard_from(addrs[2])  # heard again: now the latest
        assert e.peers()[-1] == addrs[2]
        now[0] = 110.0
        assert len(e.peers()) == MAX_PEERS
        now[0] = 110.5
        e.heard_from(addrs[3])
        assert e.peers() == [addrs[3]]  # the others were silent for more than 10 s
    finally:
        e.close()


def test_udpout_ignores_who_talks() -> None:
    e = UdpEndpoint("udpout:127.0.0.1:9")
    try:
        e.heard_from(("127.0.0.1", 5555))
        assert e.peers() == [("127.0.0.1", 9)]
    finally:
        e.close()


def test_bind_failure_is_a_connect_error() -> None:
    first = UdpEndpoint("udpin:127.0.0.1:0")
    try:
        with pytest.raises(ConnectError, match="cannot bind"):
            UdpEndpoint(f"udpin:127.0.0.1:{first.local_address[1]}")
    finally:
        first.close()
