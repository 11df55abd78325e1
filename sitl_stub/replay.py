"""``sitl-stub --replay FILE.tlog``: play a recorded vehicle's telemetry to a controller.

The chosen autopilot's packets (every component of its system id) go out as recorded, raw bytes
and all, at the recorded timing (the tlog timestamps, divided by ``--speed``). COMMAND_LONGs are
answered with COMMAND_ACK ACCEPTED from the replayed system (the recorded COMMAND_ACKs are
not played: they answered the recorded flight's commands); nothing else reacts: the vehicle
does not fly, setpoints are only counted. With ``udpin`` the playback starts when the first
peer talks; with ``udpout`` at once. Ends at the end of the file (or on SIGINT/SIGTERM).
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from offboard import resources
from offboard.link import tlog_scan
from offboard.protocol import ids, tlog
from sitl_stub.endpoint import Address, ConnectError, UdpEndpoint
from sitl_stub.mavlink import mavlink2
from sitl_stub.records import write_json

MAX_WAIT_S = 0.05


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
    chosen = tlog.choose_autopilot(aps, system_id)
    if chosen is None and system_id is None:
        raise ReplayError(f"{name}: no autopilot HEARTBEAT in the log")
    if chosen is None:
        have = ", ".join(str(a.system_id) for a in aps) or "none"
        raise ReplayError(f"{name}: no autopilot with system id {system_id} (have: {have})")
    system_id = chosen.system_id
    # its recorded COMMAND_ACKs answered the recorded flight's commands: ours replace them
    sel = np.flatnonzero(ix.good & (ix.sysid == system_id) & (ix.msgid != ids.MSG_COMMAND_ACK))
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
        # every peer ever heard from (up to MAX_PEERS) gets the whole playback
        self.endpoint = UdpEndpoint(connect, peer_timeout_s=math.inf)
        self.kind = self.endpoint.kind
        self.local_address: Address = self.endpoint.local_address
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
        where = self.endpoint.describe()
        return (
            f"sitl-stub: replaying system {self.plist.system_id}: "
            f"{len(self.plist.packets)} packets over {self.plist.span_s:.1f} s, {where}"
        )

    def stop(self) -> None:
        self._stop.set()

    def run(self, install_signals: bool = True) -> int:
        old: dict[signal.Signals, Any] = {}
        if install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda *_: self._stop.set())
        try:
            while not self.endpoint.peers() and not self._stop.is_set():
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
        self.endpoint.close()

    def _send(self, data: bytes) -> None:
        self.counters["packets_sent"] += self.endpoint.send(data)

    def _poll(self, timeout: float) -> None:
        for data, addr in self.endpoint.poll(timeout):
            self._arrived(data, addr)

    def _for_us(self, target_system: int) -> bool:
        return target_system in (0, self.plist.system_id)

    def _arrived(self, data: bytes, addr: Address) -> None:
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # any bytes: never take the replay down
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            self.counters["packets_received"] += 1
            self.endpoint.heard_from(addr)
            mid = m.get_msgId()
            if mid == ids.MSG_SET_ATTITUDE_TARGET:
                self.counters["setpoints_received"] += 1
            elif mid == ids.MSG_COMMAND_LONG and self._for_us(m.target_system):
                ack = mavlink2.MAVLink_command_ack_message(
                    m.command,
                    ids.RESULT_ACCEPTED,
                    0,
                    0,
                    m.get_srcSystem(),
                    m.get_srcComponent(),
                )
                if self.endpoint.send_to(bytes(ack.pack(self._tx)), addr):
                    self.counters["commands_acked"] += 1


def run_replay(
    path: Path, connect: str, speed: float, system_id: int | None, json_path: Path | None, say: Any
) -> int:
    """The --replay entry point: 0 played, 1 socket problem, 2 bad input."""
    import sys

    try:  # a regular file, small enough to index within the memory limit
        data = resources.read_tlog_input(path)
    except resources.InputFileError as exc:
        sys.stderr.write(f"sitl-stub: error: cannot read {exc}\n")
        return 2
    except resources.ResourceLimitError as exc:
        sys.stderr.write(f"sitl-stub: error: {exc}\n")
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
