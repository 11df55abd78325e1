"""Peer binding on a listening link (issue 12, item 4): strangers never get our stream.

Once the vehicle is known, a udpin ``Connection`` sends to the vehicle's address only; it
follows the vehicle to a new source port with one warning; the table of senders stays bounded
whatever floods the port (counted as entries, not RSS).
"""

from __future__ import annotations

import json
import os
import select
import socket
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

os.environ["MAVLINK20"] = "1"

from flights import Fly, stop, stub

from offboard.demo import free_udp_port
from offboard.link import convert
from offboard.link.connection import Connection
from offboard.link.peers import MAX_CANDIDATES, MAX_SOURCES, PeerTable
from offboard.protocol.dialect import mavlink

V = ("127.0.0.1", 40001)


def test_strangers_before_the_vehicle_are_bounded_and_expire() -> None:
    t = PeerTable(candidate_timeout_s=5.0)
    for port in range(10_000):
        t.heard(("127.0.0.1", 20_000 + port), [(200, port % 250)], now=0.001 * port)
    assert len(t) <= MAX_CANDIDATES + MAX_SOURCES
    assert len(t.targets(now=10.0)) == MAX_CANDIDATES  # the most recent ones
    assert t.targets(now=100.0) == []  # all expired


def test_datagrams_without_a_genuine_packet_make_no_candidate() -> None:
    t = PeerTable()
    t.heard(V, [], now=0.0)
    assert t.targets(now=0.0) == [] and len(t) == 0


def test_after_binding_only_the_vehicle_is_a_target_whatever_floods() -> None:
    t = PeerTable()
    t.heard(("127.0.0.1", 9), [(255, 190)], now=0.0)  # a GCS, before the vehicle
    t.heard(V, [(1, 1)], now=0.0)
    assert t.bind((1, 1)) == V
    for port in range(10_000):
        assert t.heard(("127.0.0.1", 20_000 + port), [(7, 1)], now=1.0) is None
    assert t.targets(now=1.0) == [V]
    assert t.strangers == 10_000
    assert len(t) == 0  # nothing is kept for them


def test_the_vehicle_is_followed_to_a_new_address() -> None:
    t = PeerTable()
    t.heard(V, [(1, 1)], now=0.0)
    t.bind((1, 1))
    moved = ("127.0.0.1", 40002)
    assert t.heard(moved, [(1, 1)], now=1.0) == V
    assert t.targets(now=1.0) == [moved] and t.moves == 1
    assert t.heard(moved, [(1, 1)], now=1.1) is None  # it stays


def test_binding_waits_for_a_genuine_packet_from_the_vehicle() -> None:
    t = PeerTable()
    t.heard(("127.0.0.1", 9), [(255, 190)], now=0.0)
    assert t.bind((1, 1)) is None and t.vehicle is None


# --- a real udpin Connection on loopback --------------------------------------------------------


def _heartbeat(tx: mavlink.MAVLink) -> bytes:
    return bytes(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            convert.px4_custom_mode(3),
            mavlink.MAV_STATE_STANDBY,
            3,
        ).pack(tx)
    )


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.0)
    return s


def _drain(s: socket.socket) -> int:
    n = 0
    while True:
        try:
            s.recv(65535)
        except (BlockingIOError, InterruptedError):
            return n
        n += 1


def _receive_now(conn: Connection) -> list:
    """Every message already there."""
    got = []
    while (msg := conn.receive()) is not None:
        got.append(msg)
    return got


def _receive_all(conn: Connection, seconds: float = 0.3) -> list:
    got = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = conn.receive()
        if msg is None:
            conn.wait(0.01)
            continue
        got.append(msg)
    return got


@pytest.fixture
def link(tmp_path: Path):
    port = free_udp_port()
    known = SimpleNamespace(vehicle=None)
    warnings: list[str] = []
    conn = Connection(
        f"udpin:127.0.0.1:{port}", vehicle=lambda: known.vehicle, on_warning=warnings.append
    )
    yield conn, port, known, warnings
    conn.close()


def test_a_flooding_stranger_receives_nothing_once_the_vehicle_is_known(link) -> None:
    conn, port, known, _ = link
    vehicle, stranger = _udp(), _udp()
    vtx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    stx = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    stranger.sendto(_heartbeat(stx), ("127.0.0.1", port))
    _receive_all(conn, 0.2)
    conn.send(convert.heartbeat())  # before the vehicle: the stranger is a candidate
    time.sleep(0.05)
    assert _drain(stranger) == 1

    vehicle.sendto(_heartbeat(vtx), ("127.0.0.1", port))
    _receive_all(conn, 0.2)
    known.vehicle = SimpleNamespace(system_id=1, component_id=1)  # what the session chose

    stop = threading.Event()

    def flood() -> None:
        n = 0
        while not stop.is_set():
            stranger.sendto(_heartbeat(stx) if n % 2 else b"\x00garbage", ("127.0.0.1", port))
            n += 1
            time.sleep(0.0005)

    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    try:
        for _ in range(50):
            conn.send(convert.heartbeat())
            _receive_now(conn)
            time.sleep(0.002)
    finally:
        stop.set()
        flooder.join(5)
    time.sleep(0.05)
    assert _drain(stranger) == 0
    assert _drain(vehicle) == 50
    assert conn.peers is not None
    assert conn.peers.targets(time.monotonic()) == [vehicle.getsockname()]
    assert conn.peers.strangers > 0 and len(conn.peers) == 0
    vehicle.close()
    stranger.close()


def test_the_vehicle_moving_source_port_keeps_the_link(link) -> None:
    conn, port, known, warnings = link
    old, new = _udp(), _udp()
    vtx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    old.sendto(_heartbeat(vtx), ("127.0.0.1", port))
    _receive_all(conn, 0.2)
    known.vehicle = SimpleNamespace(system_id=1, component_id=1)
    conn.send(convert.heartbeat())
    time.sleep(0.05)
    assert _drain(old) == 1

    for _ in range(3):  # the vehicle comes back from another port (a restarted link, NAT)
        new.sendto(_heartbeat(vtx), ("127.0.0.1", port))
    got = _receive_all(conn, 0.2)
    assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3  # its packets are still used
    conn.send(convert.heartbeat())
    time.sleep(0.05)
    assert _drain(new) == 1 and _drain(old) == 0
    assert len(warnings) == 1 and "following it" in warnings[0]
    old.close()
    new.close()


def test_ten_thousand_stranger_ports_leave_the_table_bounded(link) -> None:
    conn, port, _known, _ = link
    stx = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    packet = _heartbeat(stx)
    socks = []
    received = 0
    for _ in range(10_000):  # 10,000 source ports, 100 sockets open at a time
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.sendto(packet, ("127.0.0.1", port))
        socks.append(s)
        if len(socks) == 100:
            received += len(_receive_now(conn))
            for s in socks:
                s.close()
            socks = []
    assert conn.peers is not None
    assert len(conn.peers) <= MAX_CANDIDATES + MAX_SOURCES
    assert len(conn.peers.targets(time.monotonic())) <= MAX_CANDIDATES
    assert received > 1000  # they did arrive and were decoded


def _signer(key: bytes, sysid: int = 1, compid: int = 1) -> mavlink.MAVLink:
    tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    tx.signing.secret_key = key
    tx.signing.sign_outgoing = True
    tx.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    return tx


def test_with_signing_a_forged_vehicle_neither_binds_nor_moves_it() -> None:
    key, wrong = bytes(range(32)), bytes(range(1, 33))
    port = free_udp_port()
    known = SimpleNamespace(vehicle=SimpleNamespace(system_id=1, component_id=1))
    warnings: list[str] = []
    conn = Connection(
        f"udpin:127.0.0.1:{port}",
        key=key,
        vehicle=lambda: known.vehicle,
        on_warning=warnings.append,
    )
    vehicle, attacker = _udp(), _udp()
    try:
        attacker.sendto(_heartbeat(_signer(wrong)), ("127.0.0.1", port))  # first, and forged
        got = _receive_all(conn, 0.2)
        assert [m.get_type() for m in got] == ["BAD_DATA"]
        assert conn.peers is not None and conn.peers.vehicle is None
        vehicle.sendto(_heartbeat(_signer(key)), ("127.0.0.1", port))
        got = _receive_all(conn, 0.2)
        assert [m.get_type() for m in got] == ["HEARTBEAT"]
        assert conn.peers.vehicle == vehicle.getsockname()
        for _ in range(20):
            attacker.sendto(_heartbeat(_signer(wrong)), ("127.0.0.1", port))
        _receive_all(conn, 0.2)
        for _ in range(5):
            conn.send(convert.heartbeat())
        time.sleep(0.05)
        assert _drain(attacker) == 0 and _drain(vehicle) == 5
        assert conn.peers.moves == 0 and warnings == []
    finally:
        conn.close()
        vehicle.close()
        attacker.close()


# --- end to end: the vehicle changes source port mid-flight -------------------------------------


class PortHopper:
    """A UDP relay between the stub (udpout to ``port``) and fly (udpin ``fly_port``) that sends
    the vehicle's packets to fly from one source port, then, after ``hop()``, from another."""

    def __init__(self, fly_port: int) -> None:
        self.fly = ("127.0.0.1", fly_port)
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 0))
        self.port = self.a.getsockname()[1]
        self.b = [_udp(), _udp()]
        self.current = 0
        self.stub: tuple[str, int] | None = None
        self.to_old_after_hop = 0  # datagrams fly sent to the old port after the hop
        self.hopped_at: float | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def hop(self) -> None:
        self.current = 1
        self.hopped_at = time.monotonic()

    def _run(self) -> None:
        socks = [self.a, *self.b]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.a:
                    self.stub = addr
                    self.b[self.current].sendto(data, self.fly)
                    continue
                if s is self.b[0] and self.hopped_at is not None:
                    # fly's answers to the old port once it has had 0.5 s to see the new one
                    if time.monotonic() - self.hopped_at > 0.5:
                        self.to_old_after_hop += 1
                if self.stub is not None:
                    self.a.sendto(data, self.stub)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(5)
        for s in (self.a, *self.b):
            s.close()


@pytest.mark.slow  # real time: the stub free-runs on the wall clock
def test_a_flight_survives_the_vehicle_changing_source_port(tmp_path: Path) -> None:
    port = free_udp_port()
    relay = None
    vehicle = None
    with Fly(
        port, tmp_path / "log", "--json", str(tmp_path / "summary.json"), "--duration", "4"
    ) as fly:
        try:
            relay = PortHopper(port)
            vehicle = stub("--connect", f"udpout:127.0.0.1:{relay.port}")
            fly.wait_line("armed", 120)
            time.sleep(1.0)
            relay.hop()
            fly.proc.wait(240)
        finally:
            stop(vehicle)
            if relay is not None:
                relay.close()
    text = fly.text
    assert fly.proc.returncode == 0, text
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["failsafe"] is None, s
    assert text.count("now sends from") == 1, text  # warned once
    assert relay.to_old_after_hop == 0
