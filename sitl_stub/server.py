"""The stub's UDP endpoint: sockets, real-time or lockstep pacing, link faults, records.

The server is the only part that touches sockets, files and the wall clock. It drives a
``Vehicle`` (pure, simulated clock) and is structured so that other sources of input (a tlog
replay, issue 5) can feed ``_process_datagram`` instead of the socket.

Clock:
- real time: simulated time follows the monotonic wall clock (it slips, rather than bursting,
  when the machine falls more than 0.25 s behind).
- lockstep: simulated time stays at 0 until the first valid packet from a peer (or
  ``lockstep_start_timeout_s`` of wall time), HEARTBEAT going out at 1 Hz of wall time
  meanwhile. Then after each telemetry frame that put a LOCAL_POSITION_NED on the wire the
  vehicle waits for one valid SET_ATTITUDE_TARGET answering it. A setpoint whose
  time_boot_ms names an earlier frame (not 0) is stale: a duplicate or a late answer, it is
  counted as rejected ('stale_lockstep') and not applied, so arrival order cannot change the
  trajectory. If no answer comes within ``lockstep_timeout_s`` of wall time, the vehicle
  free-runs in real time until a setpoint
  arrives, so a dead controller still trips the offboard-loss failsafe in simulated time.
"""

from __future__ import annotations

import heapq
import math
import select
import signal
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sitl_stub.mavlink import Codec, mavlink2, split_datagram, strip_signature
from sitl_stub.records import Stats, TlogWriter, TruthWriter, write_json
from sitl_stub.vehicle import (
    ATTITUDE,
    HEARTBEAT,
    LOCAL_POSITION_NED,
    TRUTH_COLUMNS,
    Vehicle,
    VehicleOptions,
)

MAX_WAIT_S = 0.05  # longest sleep in the loop (signals, stop requests)
MAX_TICKS_PER_CALL = 2000  # keep the socket serviced when the clock runs ahead
REALTIME_SLIP_S = 0.25
MAX_PEERS = 8  # udpin: answer up to this many recent peers (a GCS and an offboard program)
PEER_TIMEOUT_S = 10.0


class ConnectError(ValueError):
    """A --connect URL that cannot be used."""


def parse_connect(url: str) -> tuple[str, str, int]:
    """'udpin:HOST:PORT' | 'udp:HOST:PORT' | 'udpout:HOST:PORT' -> (kind, host, port)."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in ("udpin", "udp", "udpout"):
        raise ConnectError(
            f"unsupported connection {url!r} (use udpin:HOST:PORT or udpout:HOST:PORT)"
        )
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ConnectError(f"expected HOST:PORT in {url!r}")
    try:
        port = int(port_text)
    except ValueError:
        raise ConnectError(f"bad port in {url!r}") from None
    kind = "udpout" if scheme == "udpout" else "udpin"
    if not (0 <= port <= 65535) or (kind == "udpout" and port == 0):
        raise ConnectError(f"bad port in {url!r}")
    return kind, host, port


def poll_datagrams(
    sock: socket.socket, timeout: float, handle: Callable[[bytes, tuple[str, int]], None]
) -> None:
    """Wait up to timeout s for datagrams on a non-blocking socket and hand each to handle."""
    try:
        ready, _, _ = select.select([sock], [], [], timeout)
    except (OSError, ValueError):
        return
    if not ready:
        return
    for _ in range(1000):
        try:
            data, addr = sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            # e.g. ECONNREFUSED reported for an earlier send to a closed port
            continue
        handle(data, addr)


@dataclass
class ServerOptions:
    """How the vehicle is connected, paced and recorded."""

    connect: str = "udpout:127.0.0.1:14540"
    lockstep: bool = False
    lockstep_timeout_s: float = 0.5
    lockstep_start_timeout_s: float = 3.0
    duration_s: float | None = None  # simulated seconds
    log_dir: Path | None = None
    json_path: Path | None = None
    signing_key: bytes | None = None
    seed: int = 0
    drop: float = 0.0
    latency_ms: float = 0.0
    duplicate: float = 0.0


class Server:
    """One stub vehicle on one UDP socket."""

    def __init__(self, vopts: VehicleOptions, sopts: ServerOptions) -> None:
        self.sopts = sopts
        kind, host, port = parse_connect(sopts.connect)
        seeds = np.random.SeedSequence(sopts.seed).spawn(5)
        rngs = [np.random.default_rng(s) for s in seeds]
        self.vehicle = Vehicle(vopts, rngs[0], rngs[1])
        self._rng_out, self._rng_in, self._rng_wall = rngs[2], rngs[3], rngs[4]
        self.codec = Codec(key=sopts.signing_key)
        self.stats = Stats()
        self.kind = kind
        try:
            infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise ConnectError(f"cannot resolve {host!r}: {exc}") from None
        addr = infos[0][4]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        try:
            if kind == "udpin":
                self.sock.bind(addr)
                self.peer: tuple[str, int] | None = None
            else:
                self.sock.bind(("0.0.0.0", 0))
                self.peer = (addr[0], addr[1])
        except OSError as exc:
            self.sock.close()
            raise ConnectError(f"cannot bind {sopts.connect}: {exc}") from None
        self.sock.setblocking(False)
        self.local_address: tuple[str, int] = self.sock.getsockname()
        self._peer_seen: dict[tuple[str, int], float] = {}
        self._stop = threading.Event()
        self._latency_us = round(sopts.latency_ms * 1000)
        self._out_q: list[tuple[int, int, bytes, bytes, bool, int]] = []
        self._in_q: list[tuple[int, int, bytes, tuple[str, int], bool]] = []
        self._seq = 0
        # lockstep state
        self._clock_started = not sopts.lockstep
        self._waiting = False
        self._wait_deadline = 0.0
        self._unanswered = False
        self._free_run = not sopts.lockstep
        self._frames: deque[int] = deque(maxlen=64)
        self._last_hb_wall = -math.inf
        # records
        self._tlog: TlogWriter | None = None
        self._truth: TruthWriter | None = None
        if sopts.log_dir is not None:
            sopts.log_dir.mkdir(parents=True, exist_ok=True)
            self._tlog = TlogWriter(sopts.log_dir / "vehicle.tlog")
            self._truth = TruthWriter(sopts.log_dir / "truth.csv", list(TRUTH_COLUMNS))
        self._unix0_us = int(time.time() * 1e6)
        self._wall0 = time.monotonic()
        self._anchor_wall = self._wall0
        self._anchor_us = 0
        self._last_flush = self._wall0
        self._finished = False

    # ---- public -------------------------------------------------------------------------
    def describe(self) -> str:
        """The one start-up line: where the vehicle listens or sends."""
        host, port = self.local_address
        if self.kind == "udpin":
            where = f"listening on udp {host}:{port}"
        else:
            assert self.peer is not None
            where = f"sending to udp {self.peer[0]}:{self.peer[1]} from udp {host}:{port}"
        clock = "lockstep" if self.sopts.lockstep else "real time"
        signing = ", signing" if self.sopts.signing_key is not None else ""
        return f"sitl-stub: PX4-like vehicle sysid 1 compid 1 {where} (MAVLink 2, {clock}{signing})"

    def stop(self) -> None:
        """Ask the loop to end (thread-safe); records are flushed by run()."""
        self._stop.set()

    def run(self, install_signals: bool = True) -> int:
        """Serve until --duration of simulated time, stop() or SIGINT/SIGTERM. -> exit code."""
        old: dict[int, Any] = {}
        if install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda *_: self._stop.set())
        try:
            if self._clock_started:
                self._start_clock()
            while not self._stop.is_set() and not self._duration_reached():
                self._poll(self._timeout())
                now = time.monotonic()
                self._release_in()
                self._advance(now)
                self._wall_heartbeat(now)
                if now - self._last_flush > 1.0:
                    self._flush()
                    self._last_flush = now
        finally:
            self.finish()
            for sig, handler in old.items():
                signal.signal(sig, handler)
        return 0

    def finish(self) -> None:
        """Write and close all records (idempotent)."""
        if self._finished:
            return
        self._finished = True
        if self._tlog is not None:
            self._tlog.close()
        if self._truth is not None:
            self._truth.close()
        if self.sopts.json_path is not None:
            write_json(self.sopts.json_path, self.summary())
        self.sock.close()

    def summary(self) -> dict[str, Any]:
        a = self.vehicle.autopilot
        return self.stats.to_json(
            {
                "setpoints_applied": a.counters.setpoints_applied,
                "failsafes": a.counters.failsafes,
                "setpoints_valid": a.counters.setpoints_valid,
                "sim_time_s": self.vehicle.t_us / 1e6,
                "mode": a.mode_name,
                "armed": a.armed,
                "lockstep": self.sopts.lockstep,
            }
        )

    # ---- clock --------------------------------------------------------------------------
    def _duration_reached(self) -> bool:
        d = self.sopts.duration_s
        return d is not None and self.vehicle.t_us >= round(d * 1e6)

    def _start_clock(self) -> None:
        self._clock_started = True
        if self.sopts.lockstep and self.peer is None:
            self._free_run = True  # nobody to answer yet: real time until a setpoint comes
        self._send_all(self.vehicle.start())
        self._truth_row()
        if self.sopts.lockstep and self._unanswered and not self._free_run:
            self._begin_wait()
        self._anchor_wall, self._anchor_us = time.monotonic(), self.vehicle.t_us

    def _begin_wait(self) -> None:
        self._waiting = True
        self._wait_deadline = time.monotonic() + self.sopts.lockstep_timeout_s

    def _timeout(self) -> float:
        now = time.monotonic()
        if not self._clock_started:
            return MAX_WAIT_S
        if self._free_run:
            # sleep until something is due on the wire (packets wake us up earlier)
            event_us = self.vehicle.next_event_us()
            for q in (self._out_q, self._in_q):
                if q:
                    event_us = min(event_us, q[0][0])
            event_us = max(event_us, self.vehicle.t_us + self.vehicle.tick_us)
            nxt = self._anchor_wall + (event_us - self._anchor_us) / 1e6
            return min(MAX_WAIT_S, max(0.0, nxt - now))
        if self._waiting:
            return min(MAX_WAIT_S, max(0.0, self._wait_deadline - now))
        return 0.0

    def _advance(self, now: float) -> None:
        v = self.vehicle
        if not self._clock_started:
            if now - self._wall0 >= self.sopts.lockstep_start_timeout_s:
                self._start_clock()
            return
        if self._free_run:
            target_us = self._anchor_us + int((now - self._anchor_wall) * 1e6)
            n = 0
            while v.t_us + v.tick_us <= target_us and n < MAX_TICKS_PER_CALL:
                self._tick()
                n += 1
                if self._duration_reached() or not self._free_run:
                    return
            if target_us - v.t_us > REALTIME_SLIP_S * 1e6:
                self._anchor_wall, self._anchor_us = now, v.t_us
            return
        if self._waiting:
            if now < self._wait_deadline:
                return
            self._waiting = False
            self.stats.lockstep_fallbacks += 1
            self._free_run = True
            self._anchor_wall, self._anchor_us = now, v.t_us
            return
        for _ in range(MAX_TICKS_PER_CALL):
            boundary = self._tick()
            if self._duration_reached():
                return
            if boundary and self._unanswered:
                self._begin_wait()
                return

    def _tick(self) -> bool:
        msgs, boundary = self.vehicle.step()
        self._release_in()
        self._send_all(msgs)
        self._release_out()
        if boundary:
            self._truth_row()
        return boundary

    def _stale(self, time_boot_ms: int) -> bool:
        """Lockstep: does a setpoint's time_boot_ms name a frame older than the latest?"""
        if not self.sopts.lockstep or not self._frames or time_boot_ms == 0:
            return False  # 0: the sender does not say which frame it answers
        return time_boot_ms != self._frames[-1] and time_boot_ms in self._frames

    def _answered(self, time_boot_ms: int) -> None:
        """A valid setpoint arrived: in lockstep it releases the clock."""
        if not self.sopts.lockstep or self._stale(time_boot_ms):
            return
        self._unanswered = False
        self._waiting = False
        if self._free_run:
            self._free_run = False

    def _wall_heartbeat(self, now: float) -> None:
        """In lockstep, a HEARTBEAT at least every wall second (discovery, link keep-alive)."""
        if self.sopts.lockstep and now - self._last_hb_wall >= 1.0:
            self._send(self.vehicle.heartbeat(), rng=self._rng_wall)

    # ---- outgoing -----------------------------------------------------------------------
    def _primary_id(self) -> int:
        iv = self.vehicle.streams.intervals
        return LOCAL_POSITION_NED if iv.get(LOCAL_POSITION_NED) is not None else ATTITUDE

    def _send_all(self, msgs: list[mavlink2.MAVLink_message], reply: bool = False) -> None:
        for m in msgs:
            self._send(m, reply=reply)

    def _send(
        self,
        msg: mavlink2.MAVLink_message,
        rng: np.random.Generator | None = None,
        reply: bool = False,
    ) -> None:
        """Through the simulated link faults onto the wire. In lockstep, replies (ACKs and
        requested messages) and wall-clock heartbeats skip the latency: the simulated clock
        stands still while the vehicle waits for an answer, so they would never arrive."""
        rng = rng or self._rng_out
        wire, clean = self.codec.pack(msg)
        mid = msg.get_msgId()
        primary = mid == self._primary_id()
        t_ms = getattr(msg, "time_boot_ms", 0) if primary else 0
        if mid == HEARTBEAT:
            self._last_hb_wall = time.monotonic()
        s = self.sopts
        if s.drop > 0.0 and rng.random() < s.drop:
            self.stats.link_dropped_out += 1
            return
        copies = 1
        if s.duplicate > 0.0 and rng.random() < s.duplicate:
            copies = 2
            self.stats.link_duplicated_out += 1
        for _ in range(copies):
            delayed = self._latency_us > 0 and not (
                self.sopts.lockstep and (reply or rng is self._rng_wall)
            )
            if delayed:
                self._seq += 1
                release = self.vehicle.t_us + self._latency_us
                heapq.heappush(self._out_q, (release, self._seq, wire, clean, primary, t_ms))
            else:
                self._wire_out(wire, clean, primary, t_ms)

    def _release_out(self) -> None:
        t = self.vehicle.t_us
        while self._out_q and self._out_q[0][0] <= t:
            _, _, wire, clean, primary, t_ms = heapq.heappop(self._out_q)
            self._wire_out(wire, clean, primary, t_ms)

    def _wire_out(self, wire: bytes, clean: bytes, primary: bool, t_ms: int) -> None:
        peers = self._peers()
        if not peers:
            return
        sent = False
        for peer in peers:
            try:
                self.sock.sendto(wire, peer)
                sent = True
            except OSError:
                pass  # nobody listening (ICMP port unreachable) or a full buffer: UDP loses it
        if not sent:
            return
        self.stats.packets_sent += 1
        if self._tlog is not None:
            self._tlog.write(self._log_us(), clean)
        if primary:
            self._unanswered = True
            self._frames.append(t_ms)

    def _heard_from(self, addr: tuple[str, int]) -> None:
        """udpin: remember who talks to us; the latest is ``peer``."""
        self._peer_seen.pop(addr, None)
        self._peer_seen[addr] = time.monotonic()
        while len(self._peer_seen) > MAX_PEERS:
            self._peer_seen.pop(next(iter(self._peer_seen)))
        self.peer = addr

    def _peers(self) -> list[tuple[str, int]]:
        """Where to send: the fixed udpout peer, or every udpin peer heard from recently."""
        if self.kind == "udpout":
            return [self.peer] if self.peer is not None else []
        now = time.monotonic()
        return [a for a, seen in self._peer_seen.items() if now - seen <= PEER_TIMEOUT_S]

    def _log_us(self) -> int:
        if self.sopts.lockstep:
            return self._unix0_us + self.vehicle.t_us
        return int(time.time() * 1e6)

    def _truth_row(self) -> None:
        if self._truth is not None:
            self._truth.write(self.vehicle.truth_row())

    def _flush(self) -> None:
        if self._tlog is not None:
            self._tlog.flush()
        if self._truth is not None:
            self._truth.flush()

    # ---- incoming -----------------------------------------------------------------------
    def _poll(self, timeout: float) -> None:
        poll_datagrams(self.sock, timeout, self._datagram_arrived)

    def _datagram_arrived(self, data: bytes, addr: tuple[str, int]) -> None:
        s = self.sopts
        if not (s.drop > 0.0 or s.duplicate > 0.0 or self._latency_us > 0):
            self._process_datagram(data, addr, answer=True)
            return
        stale = False
        t_ms = None
        if s.lockstep:
            # The controller answered, whatever the simulated link does with its answer next:
            # the clock is released now (and staleness judged now), so that the faults stay
            # deterministic.
            t_ms = self._peek_setpoint(data)
            if t_ms is not None:
                stale = self._stale(t_ms)
                self._answered(t_ms)
        if s.drop > 0.0 and self._rng_in.random() < s.drop:
            self.stats.link_dropped_in += 1
            return
        copies = 1
        if s.duplicate > 0.0 and self._rng_in.random() < s.duplicate:
            copies = 2
            self.stats.link_duplicated_in += 1
        # In lockstep only setpoints are delayed (commands would wait for a clock that waits).
        if self._latency_us > 0 and (not s.lockstep or t_ms is not None):
            for _ in range(copies):
                self._seq += 1
                release = self.vehicle.t_us + self._latency_us
                heapq.heappush(self._in_q, (release, self._seq, data, addr, stale))
            return
        for _ in range(copies):
            self._process_datagram(data, addr, answer=False, stale=stale)

    def _release_in(self) -> None:
        t = self.vehicle.t_us
        while self._in_q and self._in_q[0][0] <= t:
            _, _, data, addr, stale = heapq.heappop(self._in_q)
            self._process_datagram(data, addr, answer=False, stale=stale)

    def _peek_setpoint(self, data: bytes) -> int | None:
        """time_boot_ms of a valid-looking SET_ATTITUDE_TARGET in data (for lockstep), else None."""
        peek = Codec()
        for piece in split_datagram(data):
            if piece.reason is not None or not self.codec.signature_ok(piece.data):
                continue
            msg, _reason = peek.decode(piece.data)
            if msg is not None and msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
                if not msg.type_mask & 64 and math.isfinite(msg.thrust) and 0 <= msg.thrust <= 1:
                    return int(msg.time_boot_ms)
        return None

    def _process_datagram(
        self, data: bytes, addr: tuple[str, int], answer: bool, stale: bool | None = None
    ) -> None:
        """Frame, check, decode and apply one datagram; every piece is counted, none raises.

        answer: a valid setpoint in it may release the lockstep clock. stale: whether its
        setpoint was judged stale on arrival (None: judge now).
        """
        self.stats.datagrams_received += 1
        for piece in split_datagram(data):
            if piece.reason is not None:
                self.stats.reject(piece.reason)
                continue
            msg, reason = self.codec.decode(piece.data)
            if msg is None:
                self.stats.reject(reason or "bad_packet")
                continue
            is_sp = msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
            if is_sp and (self._stale(int(msg.time_boot_ms)) if stale is None else stale):
                # lockstep: an answer to an earlier frame (a duplicate, a slow client); applying
                # it now would make the trajectory depend on arrival order
                self.stats.reject("stale_lockstep")
                continue
            try:
                replies, reason = self.vehicle.handle(msg)
            except Exception:  # the vehicle must outlive any input
                replies, reason = [], "handler_error"
            if reason is not None:
                self.stats.reject(reason)
                continue
            self.stats.accept()
            if self.kind == "udpin":
                self._heard_from(addr)
            if self._tlog is not None:
                self._tlog.write(self._log_us(), strip_signature(piece.data))
            if not self._clock_started:
                self._start_clock()
            self._send_all(replies, reply=True)
            if answer and is_sp:
                self._answered(int(msg.time_boot_ms))


def print_line(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()
