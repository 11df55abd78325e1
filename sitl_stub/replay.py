"""``sitl-stub --replay FILE.tlog``: play a recorded vehicle's telemetry to a controller.

The chosen autopilot's packets (every component of its system id) go out as recorded, raw bytes
and all, at the recorded timing (the tlog timestamps, divided by ``--speed``). COMMAND_LONGs are
answered with COMMAND_ACK ACCEPTED from the replayed system (the recorded COMMAND_ACKs are
not played: they answered the recorded flight's commands); nothing else reacts: the vehicle
does not fly, setpoints are only counted. With ``udpin`` the playback starts when the first
peer talks; with ``udpout`` at once. Ends at the end of the file (or on SIGINT/SIGTERM).
"""

from __future__ import annotations

import signal
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from offboard.link import tlog_scan
from sitl_stub.mavlink import mavlink2
from sitl_stub.records import write_json
from sitl_stub.server import MAX_PEERS, ConnectError, parse_connect, poll_datagrams

MAX_WAIT_S = 0.05
MSG_COMMAND_ACK = 77


class ReplayError(ValueError):
    """A tlog that cannot be played (missing, empty, no autopilot): exit 2."""


@dataclass
class Playlist:
    """What to play: packets and their offsets from the first one, s (already / speed)."""

    system_id: int
    packets: list[bytes]
    due_s: np.ndarray
    span_s: float


def playlist(
    data: bytes, system_id: int | None = None, speed: float = 1.0, name: str = "tlog"
) -> Playlist:
    """The chosen autopilot's decodable packets and when each is due (pure)."""
    if not data:
        raise ReplayError(f"{name}: empty file")
    ix = tlog_scan.scan_bytes(data)
    if not ix.good.any():
        raise ReplayError(f"{name}: not a tlog (no MAVLink records found)")
    aps = tlog_scan.autopilots(ix)
    if system_id is None:
        chosen = next((a for a in aps if a.position_samples), aps[0] if aps else None)
        if chosen is None:
            raise ReplayError(f"{name}: no autopilot HEARTBEAT in the log")
        system_id = chosen.system_id
    elif not any(a.system_id == system_id for a in aps):
        have = ", ".join(str(a.system_id) for a in aps) or "none"
        raise ReplayError(f"{name}: no autopilot with system id {system_id} (have: {have})")
    # its recorded COMMAND_ACKs answered the recorded flight's commands: ours replace them
    sel = np.flatnonzero(ix.good & (ix.sysid == system_id) & (ix.msgid != MSG_COMMAND_ACK))
    t = ix.t_us[sel].astype(np.float64)
    rel = (t - t[0]) / 1e6 / speed
    due = np.maximum.accumulate(rel)  # a timestamp going back plays at once
    return Playlist(
        system_id, [ix.packet(int(k)) for k in sel], due, float(due[-1]) if due.size else 0.0
    )


class ReplayServer:
    """Plays a Playlist over UDP and acknowledges commands."""

    def __init__(self, plist: Playlist, connect: str, json_path: Path | None = None) -> None:
        self.plist = plist
        self.json_path = json_path
        kind, host, port = parse_connect(connect)
        self.kind = kind
        try:
            addr = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
        except OSError as exc:
            raise ConnectError(f"cannot resolve {host!r}: {exc}") from None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if kind == "udpin":
                self.sock.bind(addr)
                self.peers: dict[tuple[str, int], None] = {}
            else:
                self.sock.bind(("0.0.0.0", 0))
                self.peers = {(addr[0], addr[1]): None}
        except OSError as exc:
            self.sock.close()
            raise ConnectError(f"cannot bind {connect}: {exc}") from None
        self.sock.setblocking(False)
        self.local_address: tuple[str, int] = self.sock.getsockname()
        self._rx = mavlink2.MAVLink(None)
        self._rx.robust_parsing = True
        self._tx = mavlink2.MAVLink(None, srcSystem=plist.system_id, srcComponent=1)
        self._stop = threading.Event()
        self.counters = {
            "packets_sent": 0,
            "commands_acked": 0,
            "setpoints_received": 0,
            "packets_received": 0,
        }

    def describe(self) -> str:
        host, port = self.local_address
        if self.kind == "udpin":
            where = f"listening on udp {host}:{port}"
        else:
            peer = next(iter(self.peers))
            where = f"sending to udp {peer[0]}:{peer[1]} from udp {host}:{port}"
        return (
            f"sitl-stub: replaying system {self.plist.system_id}: "
            f"{len(self.plist.packets)} packets over {self.plist.span_s:.1f} s, {where}"
        )

    def stop(self) -> None:
        self._stop.set()

    def run(self, install_signals: bool = True) -> int:
        old: dict[int, Any] = {}
        if install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda *_: self._stop.set())
        try:
            while not self.peers and not self._stop.is_set():
                self._poll(MAX_WAIT_S)
            start = time.monotonic()
            due = self.plist.due_s
            for k, packet in enumerate(self.plist.packets):
                while not self._stop.is_set():
                    wait = start + float(due[k]) - time.monotonic()
                    if wait <= 0:
                        break
                    self._poll(min(wait, MAX_WAIT_S))
                if self._stop.is_set():
                    break
                self._send(packet)
                self._poll(0.0)
        finally:
            self.finish()
            for sig, handler in old.items():
                signal.signal(sig, handler)
        return 0

    def finish(self) -> None:
        if self.json_path is not None:
            write_json(
                self.json_path,
                {
                    **self.counters,
                    "system_id": self.plist.system_id,
                    "packets": len(self.plist.packets),
                },
            )
            self.json_path = None
        self.sock.close()

    def _send(self, data: bytes) -> None:
        for peer in list(self.peers):
            try:
                self.sock.sendto(data, peer)
                self.counters["packets_sent"] += 1
            except OSError:
                pass  # nobody listening: UDP loses it

    def _poll(self, timeout: float) -> None:
        poll_datagrams(self.sock, timeout, self._arrived)

    def _arrived(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # any bytes: never take the replay down
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            self.counters["packets_received"] += 1
            if self.kind == "udpin":
                self.peers.pop(addr, None)
                self.peers[addr] = None
                while len(self.peers) > MAX_PEERS:
                    self.peers.pop(next(iter(self.peers)))
            kind = m.get_type()
            if kind == "SET_ATTITUDE_TARGET":
                self.counters["setpoints_received"] += 1
            elif kind == "COMMAND_LONG" and m.target_system in (0, self.plist.system_id):
                ack = mavlink2.MAVLink_command_ack_message(
                    m.command,
                    mavlink2.MAV_RESULT_ACCEPTED,
                    0,
                    0,
                    m.get_srcSystem(),
                    m.get_srcComponent(),
                )
                try:
                    self.sock.sendto(bytes(ack.pack(self._tx)), addr)
                    self.counters["commands_acked"] += 1
                except OSError:
                    pass


def run_replay(
    path: Path, connect: str, speed: float, system_id: int | None, json_path: Path | None, say: Any
) -> int:
    """The --replay entry point: 0 played, 1 socket problem, 2 bad input."""
    import sys

    try:
        data = path.read_bytes()
    except OSError as exc:
        sys.stderr.write(f"sitl-stub: error: cannot read {path}: {exc.strerror or exc}\n")
        return 2
    try:
        plist = playlist(data, system_id, speed, str(path))
    except ReplayError as exc:
        sys.stderr.write(f"sitl-stub: error: {exc}\n")
        return 2
    try:
        server = ReplayServer(plist, connect, json_path)
    except (ConnectError, OSError) as exc:
        sys.stderr.write(f"sitl-stub: error: {exc}\n")
        return 1
    say(server.describe())
    try:
        return server.run()
    except KeyboardInterrupt:
        server.finish()
        return 130
