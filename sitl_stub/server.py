"""The stub vehicle's server: ties the vehicle, its clock, the link faults, the UDP endpoint and
the records together. It is the only part that touches sockets, files and the wall clock.

It drives a ``Vehicle`` (pure, simulated clock) paced by a ``Clock`` (``sitl_stub.clock``: real
time or lockstep), sends and receives through ``LinkFaults`` (``sitl_stub.faults``, one per
direction) on a ``UdpEndpoint`` (``sitl_stub.endpoint``). Other sources of input (a tlog replay,
issue 5) can feed ``_process_datagram`` instead of the socket.

Lockstep: simulated time stays at 0 until the first valid packet from a peer (or
``lockstep_start_timeout_s`` of wall time), HEARTBEAT going out at 1 Hz of wall time meanwhile.
Then after each telemetry frame that put a LOCAL_POSITION_NED on the wire the vehicle waits for
one valid SET_ATTITUDE_TARGET answering it. A setpoint whose time_boot_ms names an earlier frame
(not 0) is stale: a duplicate or a late answer, it is counted as rejected ('stale_lockstep') and
not applied, so arrival order cannot change the trajectory. If no answer comes within
``lockstep_timeout_s`` of wall time, the vehicle free-runs in real time until a setpoint
arrives, so a dead controller still trips the offboard-loss failsafe in simulated time; once a
controller has answered, ``lockstep_pause_s`` of simulated time without an answer (it is gone)
pauses the clock until the next packet other than a HEARTBEAT (a new controller connecting),
instead of free-running for ever (``sitl_stub.clock``).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from offboard.protocol import ids, type_mask
from sitl_stub.clock import Clock
from sitl_stub.endpoint import Address, ConnectError, UdpEndpoint, parse_connect, poll_all
from sitl_stub.faults import LinkFaults
from sitl_stub.mavlink import (
    ARDUPILOT_MESSAGE_IDS,
    COMMON_MESSAGE_IDS,
    Codec,
    mavlink2,
    split_datagram,
    strip_signature,
)
from sitl_stub.records import Stats, TlogWriter, TruthWriter, write_json
from sitl_stub.vehicle import TRUTH_COLUMNS, Vehicle, VehicleOptions

__all__ = ["ConnectError", "Server", "ServerOptions", "parse_connect", "print_line"]

RECEIVE_BUFFER_BYTES = 1 << 20
# Lockstep: the packets a peer gets at one moment (a frame's telemetry, the replies to one
# datagram) leave in datagrams of up to this many bytes, as PX4 fills a UDP packet: one wake-up
# of the controller per frame instead of one per message (no CPU change measurable on the
# shared machine, docs/benchmarks.md; the frame's ATTITUDE and LOCAL_POSITION_NED arrive together).
BATCH_BYTES = 1400
# Replies that every peer is told (the vehicle's news); the others go to the asker only.
BROADCAST_REPLIES = frozenset({ids.MSG_HEARTBEAT, ids.MSG_STATUSTEXT, ids.MSG_PARAM_VALUE})


@dataclass
class ServerOptions:
    """How the vehicle is connected, paced and recorded."""

    connect: str = "udpout:127.0.0.1:14540"
    gcs: tuple[str, ...] = ()  # more endpoints (--gcs, a second --connect): same telemetry
    lockstep: bool = False
    lockstep_timeout_s: float = 0.5
    lockstep_start_timeout_s: float = 3.0
    lockstep_pause_s: float | None = 30.0  # simulated s without an answer: paused (None: never)
    duration_s: float | None = None  # simulated seconds
    log_dir: Path | None = None
    json_path: Path | None = None
    signing_key: bytes | None = None
    seed: int = 0
    drop: float = 0.0
    latency_ms: float = 0.0
    duplicate: float = 0.0


class Outgoing(NamedTuple):
    """A packed packet on its way out: signed wire bytes, unsigned bytes for the tlog, and
    whether it is a telemetry frame (primary) with its time_boot_ms; to: (endpoint index,
    address) of the one peer it answers, None for every peer."""

    wire: bytes
    clean: bytes
    primary: bool
    t_ms: int
    to: tuple[int, Address] | None = None


class Incoming(NamedTuple):
    """A datagram held by the link latency; stale: judged on arrival (lockstep)."""

    data: bytes
    addr: Address
    stale: bool
    ep: int = 0


class Server:
    """One stub vehicle on its UDP sockets (--connect, then each --gcs)."""

    def __init__(self, vopts: VehicleOptions, sopts: ServerOptions) -> None:
        self.sopts = sopts
        self.endpoints: list[UdpEndpoint] = []
        try:
            for url in (sopts.connect, *sopts.gcs):
                self.endpoints.append(UdpEndpoint(url, receive_buffer_bytes=RECEIVE_BUFFER_BYTES))
        except (ConnectError, OSError):
            for ep in self.endpoints:
                ep.close()
            raise
        self.endpoint = self.endpoints[0]
        self.kind = self.endpoint.kind
        self.local_address: Address = self.endpoint.local_address
        seeds = np.random.SeedSequence(sopts.seed).spawn(5)
        rngs = [np.random.default_rng(s) for s in seeds]
        # lockstep: the clock waits for a peer, meanwhile the kernel loads on a thread; real
        # time runs from the start line on, so the kernel is loaded before it
        self.vehicle = Vehicle(vopts, rngs[0], rngs[1], defer_kernel=sopts.lockstep)
        s = sopts
        self._out: LinkFaults[Outgoing] = LinkFaults(s.drop, s.duplicate, s.latency_ms, rngs[2])
        self._in: LinkFaults[Incoming] = LinkFaults(s.drop, s.duplicate, s.latency_ms, rngs[3])
        # lockstep heartbeats on the wall clock draw their faults from a stream of their own
        self._out_wall: LinkFaults[Outgoing] = LinkFaults(s.drop, s.duplicate, 0.0, rngs[4])
        known = ARDUPILOT_MESSAGE_IDS if vopts.personality == "ardupilot" else COMMON_MESSAGE_IDS
        self.codec = Codec(key=sopts.signing_key, known_ids=known)
        self.stats = Stats()
        self._stop = threading.Event()
        self._tlog: TlogWriter | None = None
        self._truth: TruthWriter | None = None
        if sopts.log_dir is not None:
            sopts.log_dir.mkdir(parents=True, exist_ok=True)
            self._tlog = TlogWriter(sopts.log_dir / "vehicle.tlog")
            self._truth = TruthWriter(sopts.log_dir / "truth.csv", list(TRUTH_COLUMNS))
        self._unix0_us = int(time.time() * 1e6)
        wall0 = time.monotonic()
        pause = sopts.lockstep_pause_s
        self.clock = Clock(
            sopts.lockstep,
            sopts.lockstep_timeout_s,
            sopts.lockstep_start_timeout_s,
            wall0,
            pause_after_us=round(pause * 1e6) if pause is not None else None,
        )
        self.on_line = print_line  # the stub's news on stderr (a test may collect them)
        self._last_flush = wall0
        self._finished = False
        self._batch: list[Outgoing] | None = [] if sopts.lockstep else None

    @property
    def peer(self) -> Address | None:
        """The udpout peer, or the udpin peer heard from last."""
        return self.endpoint.peer

    # ---- public -------------------------------------------------------------------------
    def describe(self) -> str:
        """The one start-up line: where the vehicle listens or sends."""
        where = "; ".join(ep.describe() for ep in self.endpoints)
        clock = "lockstep" if self.sopts.lockstep else "real time"
        signing = ", signing" if self.sopts.signing_key is not None else ""
        name = self.vehicle.autopilot.NAME
        return (
            f"sitl-stub: {name}-like vehicle sysid 1 compid 1 {where} (MAVLink 2, {clock}{signing})"
        )

    def stop(self) -> None:
        """Ask the loop to end (thread-safe); records are flushed by run()."""
        self._stop.set()

    def run(self, install_signals: bool = True) -> int:
        """Serve until --duration of simulated time, stop() or SIGINT/SIGTERM. -> exit code."""
        old: dict[signal.Signals, Any] = {}
        if install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda *_: self._stop.set())
        try:
            if self.clock.started:
                self._start_clock()
            while not self._stop.is_set() and not self._duration_reached():
                self._poll(self._timeout())
                now = time.monotonic()
                self._release_in()
                self._send_batch()  # the replies, before any tick
                self._advance(now)
                self._wall_heartbeat(now)
                self._send_batch()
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
        self._send_batch()
        self._finished = True
        self.vehicle.take_kernel()  # no loader thread left running at the exit
        if self._tlog is not None:
            self._tlog.close()
        if self._truth is not None:
            self._truth.close()
        if self.sopts.json_path is not None:
            write_json(self.sopts.json_path, self.summary())
        for ep in self.endpoints:
            ep.close()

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
                "autopilot": "ardupilot"
                if a.AUTOPILOT_TYPE == ids.AUTOPILOT_ARDUPILOTMEGA
                else "px4",
                "params": a.params.as_dict(),
                "param_sets": a.params.sets,
            }
        )

    # ---- clock --------------------------------------------------------------------------
    def _duration_reached(self) -> bool:
        d = self.sopts.duration_s
        return d is not None and self.vehicle.t_us >= round(d * 1e6)

    def _start_clock(self) -> None:
        # The compiled step, loading on a thread since the start, is taken up before frame 0:
        # while the clock waits (on the wall clock) for frame 0's answer the loader would take
        # the GIL, and a loaded machine would see the lockstep timeout run out.
        self.vehicle.take_kernel()
        self.clock.begin(has_peer=self.peer is not None)
        self._send_all(self.vehicle.start())
        self._send_batch()
        self._truth_row()
        self.clock.running(time.monotonic(), self.vehicle.t_us)

    def _timeout(self) -> float:
        v = self.vehicle
        event_us = v.next_event_us()
        for faults in (self._out, self._in):
            release = faults.next_release_us()
            if release is not None:
                event_us = min(event_us, release)
        return self.clock.wait_s(time.monotonic(), v.t_us, v.tick_us, event_us)

    def _advance(self, now: float) -> None:
        v = self.vehicle
        plan = self.clock.plan(now, v.t_us, v.tick_us)
        if plan.start:
            self._start_clock()
        if plan.fell_back:
            self.stats.lockstep_fallbacks += 1
        if plan.paused:
            self.stats.lockstep_pauses += 1
            self.on_line(
                f"sitl-stub: lockstep: no setpoint for {self.sopts.lockstep_pause_s:g} s of "
                f"simulated time (t = {v.t_us / 1e6:.2f} s): the controller is gone, the "
                "clock pauses until a peer sends again"
            )
        left = plan.ticks
        while left > 0:
            quiet = min(self._quiet_ticks(), left)
            if quiet > 0:  # ticks with nothing to send or release: one compiled call
                left -= v.run_quiet(quiet)
                continue
            boundary = self._tick()
            left -= 1
            if self._duration_reached():
                return
            if self.clock.must_wait(boundary):
                self.clock.wait_for_answer(time.monotonic())
                return
        if plan.realtime:
            self.clock.settle(now, v.t_us)

    def _quiet_ticks(self) -> int:
        """How many ticks from now are physics only (Vehicle.quiet_steps), ending before the
        --duration and before any held packet is released."""
        v = self.vehicle
        limit = round(self.sopts.duration_s * 1e6) if self.sopts.duration_s is not None else None
        for faults in (self._out, self._in):
            release = faults.next_release_us()
            if release is not None:
                limit = release if limit is None else min(limit, release)
        return v.quiet_steps(limit if limit is not None else v.t_us + (1 << 40))

    def _tick(self) -> bool:
        msgs, boundary = self.vehicle.step()
        self._release_in()
        self._send_all(msgs)
        self._release_out()
        self._send_batch()  # the frame is on the wire before the clock may wait for its answer
        if boundary:
            self._truth_row()
        return boundary

    def _answered(self, time_boot_ms: int) -> None:
        """A valid setpoint arrived: in lockstep it releases the clock."""
        self.clock.answered(time_boot_ms, self.vehicle.t_us)

    def _wall_heartbeat(self, now: float) -> None:
        """In lockstep, a HEARTBEAT at least every wall second (discovery, link keep-alive)."""
        if self.clock.heartbeat_due(now):
            self._send(self.vehicle.heartbeat(), wall=True)

    # ---- outgoing -----------------------------------------------------------------------
    def _primary_id(self) -> int:
        iv = self.vehicle.streams.intervals
        if iv.get(ids.MSG_LOCAL_POSITION_NED) is not None:
            return ids.MSG_LOCAL_POSITION_NED
        return ids.MSG_ATTITUDE

    def _send_all(
        self,
        msgs: list[mavlink2.MAVLink_message],
        reply: bool = False,
        to: tuple[int, Address] | None = None,
    ) -> None:
        for m in msgs:
            only = None if m.get_msgId() in BROADCAST_REPLIES else to
            self._send(m, reply=reply, to=only)

    def _send(
        self,
        msg: mavlink2.MAVLink_message,
        wall: bool = False,
        reply: bool = False,
        to: tuple[int, Address] | None = None,
    ) -> None:
        """Through the simulated link faults onto the wire. In lockstep, replies (ACKs and
        requested messages) and wall-clock heartbeats skip the latency: the simulated clock
        stands still while the vehicle waits for an answer, so they would never arrive."""
        faults = self._out_wall if wall else self._out
        try:
            wire, clean = self.codec.pack(msg)
        except Exception:  # a field out of its wire range: a bug, counted, never fatal
            self.stats.pack_errors += 1
            return
        mid = msg.get_msgId()
        primary = mid == self._primary_id()
        t_ms = getattr(msg, "time_boot_ms", 0) if primary else 0
        out = Outgoing(wire, clean, primary, t_ms, to)
        if mid == ids.MSG_HEARTBEAT:
            self.clock.heartbeat_sent(time.monotonic())
        copies = faults.copies()
        if copies == 0:
            self.stats.link_dropped_out += 1
            return
        if copies == 2:
            self.stats.link_duplicated_out += 1
        delayed = self._out.latency_us > 0 and not (self.sopts.lockstep and (reply or wall))
        for _ in range(copies):
            if delayed:
                self._out.hold(self.vehicle.t_us, out)
            else:
                self._wire_out(out)

    def _release_out(self) -> None:
        for out in self._out.due(self.vehicle.t_us):
            self._wire_out(out)

    def _targets(self, out: Outgoing) -> list[tuple[int, Address]]:
        if out.to is not None:
            return [out.to]
        return [(i, a) for i, ep in enumerate(self.endpoints) for a in ep.peers()]

    def _wire_out(self, out: Outgoing) -> None:
        if self._batch is not None:
            self._batch.append(out)  # lockstep: sent together by _send_batch
            return
        sent = 0
        for i, addr in self._targets(out):
            if self.endpoints[i].send_to(out.wire, addr):
                sent += 1
                self.stats.peer(self._peer_name(i, addr)).sent += 1
        self._wire_sent(out, sent)

    def _send_batch(self) -> None:
        """Lockstep: the packets queued by _wire_out, in order, in as few datagrams per peer
        as fit in BATCH_BYTES; counted and logged as if each had been sent alone."""
        batch = self._batch
        if not batch:
            return
        self._batch = []
        per_target: dict[tuple[int, Address], list[int]] = {}
        for k, out in enumerate(batch):
            for target in self._targets(out):
                per_target.setdefault(target, []).append(k)
        sent = [0] * len(batch)
        for (i, addr), ks in per_target.items():
            chunk: list[int] = []
            size = 0
            for k in [*ks, -1]:
                n = len(batch[k].wire) if k >= 0 else 0
                if chunk and (k < 0 or size + n > BATCH_BYTES):
                    data = b"".join(batch[j].wire for j in chunk)
                    if self.endpoints[i].send_to(data, addr):
                        self.stats.peer(self._peer_name(i, addr)).sent += len(chunk)
                        for j in chunk:
                            sent[j] += 1
                    chunk, size = [], 0
                if k >= 0:
                    chunk.append(k)
                    size += n
        for out, n in zip(batch, sent, strict=True):
            self._wire_sent(out, n)

    def _wire_sent(self, out: Outgoing, sent: int) -> None:
        """A packet went to ``sent`` peers: counted, logged, and a frame it wants answered."""
        if not sent:
            return
        self.stats.packets_sent += 1
        if self._tlog is not None:
            self._tlog.write(self._log_us(), out.clean)
        if out.primary:
            self.clock.frame_sent(out.t_ms)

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
    def _peer_name(self, ep: int, addr: Address) -> str:
        return f"udp {addr[0]}:{addr[1]}"

    def _poll(self, timeout: float) -> None:
        for ep, data, addr in poll_all(self.endpoints, timeout):
            self._datagram_arrived(data, addr, ep)

    def _datagram_arrived(self, data: bytes, addr: Address, ep: int = 0) -> None:
        if not self._in.active:
            self._process_datagram(data, addr, answer=True, ep=ep)
            return
        stale = False
        t_ms = None
        if self.sopts.lockstep:
            # The controller answered, whatever the simulated link does with its answer next:
            # the clock is released now (and staleness judged now), so that the faults stay
            # deterministic.
            t_ms = self._peek_setpoint(data)
            if t_ms is not None:
                stale = self.clock.is_stale(t_ms)
                self._answered(t_ms)
        copies = self._in.copies()
        if copies == 0:
            self.stats.link_dropped_in += 1
            return
        if copies == 2:
            self.stats.link_duplicated_in += 1
        # In lockstep only setpoints are delayed (commands would wait for a clock that waits).
        if self._in.latency_us > 0 and (not self.sopts.lockstep or t_ms is not None):
            for _ in range(copies):
                self._in.hold(self.vehicle.t_us, Incoming(data, addr, stale, ep))
            return
        for _ in range(copies):
            self._process_datagram(data, addr, answer=False, stale=stale, ep=ep)

    def _release_in(self) -> None:
        for held in self._in.due(self.vehicle.t_us):
            self._process_datagram(held.data, held.addr, answer=False, stale=held.stale, ep=held.ep)

    def _peek_setpoint(self, data: bytes) -> int | None:
        """time_boot_ms of a valid-looking SET_ATTITUDE_TARGET in data (for lockstep), else None."""
        peek = Codec()
        for piece in split_datagram(data):
            if piece.reason is not None or not self.codec.signature_ok(piece.data):
                continue
            msg, _reason = peek.decode(piece.data)
            if msg is not None and msg.get_msgId() == ids.MSG_SET_ATTITUDE_TARGET:
                thrust_ignored = msg.type_mask & type_mask.IGNORE_THRUST
                if not thrust_ignored and math.isfinite(msg.thrust) and 0 <= msg.thrust <= 1:
                    return int(msg.time_boot_ms)
        return None

    def _process_datagram(
        self,
        data: bytes,
        addr: Address,
        answer: bool,
        stale: bool | None = None,
        ep: int = 0,
    ) -> None:
        """Frame, check, decode and apply one datagram; every piece is counted, none raises.

        answer: a valid setpoint in it may release the lockstep clock. stale: whether its
        setpoint was judged stale on arrival (None: judge now). ep: the endpoint it came in on.
        Replies are sent even when the message is counted as rejected (a DENIED ACK).
        """
        self.stats.datagrams_received += 1
        peer = self.stats.peer(self._peer_name(ep, addr))
        peer.datagrams += 1
        for piece in split_datagram(data):
            if piece.reason is not None:
                self.stats.reject(piece.reason)
                peer.rejected += 1
                continue
            msg, reason = self.codec.decode(piece.data)
            if msg is None:
                self.stats.reject(reason or "bad_packet")
                peer.rejected += 1
                continue
            is_sp = msg.get_msgId() == ids.MSG_SET_ATTITUDE_TARGET
            if is_sp and (self.clock.is_stale(int(msg.time_boot_ms)) if stale is None else stale):
                # lockstep: an answer to an earlier frame (a duplicate, a slow client); applying
                # it now would make the trajectory depend on arrival order
                self.stats.reject("stale_lockstep")
                continue
            try:
                replies, reason = self.vehicle.handle(msg)
            except Exception:  # the vehicle must outlive any input
                replies, reason = [], "handler_error"
            if msg.get_msgId() in (ids.MSG_COMMAND_LONG, ids.MSG_COMMAND_INT):
                peer.commands += 1
            if reason is not None:
                self.stats.reject(reason)
                peer.rejected += 1
                if replies and reason not in ("own_echo", "other_target"):
                    self.endpoints[ep].heard_from(addr)
                    self._send_all(replies, reply=True, to=(ep, addr))
                continue
            self.stats.accept()
            peer.accepted += 1
            self.endpoints[ep].heard_from(addr)
            if self._tlog is not None:
                self._tlog.write(self._log_us(), strip_signature(piece.data))
            if not self.clock.started:
                self._start_clock()
            elif self.clock.paused and msg.get_msgId() != ids.MSG_HEARTBEAT:
                self.clock.resume(self.vehicle.t_us)  # a controller (again), not a GCS's ping
            self._send_all(replies, reply=True, to=(ep, addr))
            if answer and is_sp:
                self._answered(int(msg.time_boot_ms))


def print_line(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()
