"""MAVLink 2 signing under attack (issue 12, item 1): forged, replayed, reordered, far-future.

The rule held here: a stream's timestamp advances only on a valid signature, so no sequence of
forged packets stops a genuine one from being accepted. It is checked on the shared
``StreamVerifier``, on the controller's pymavlink parser (``connection.install_verifier``), on
the stub's ``Codec`` and live stub, on the session's diagnosis, and end to end (a signed flight
against the stub with forged far-future HEARTBEATs sent to the controller's port).
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ["MAVLINK20"] = "1"

from flights import Fly, stop, stub
from stub_helpers import Client, stub_thread

from offboard.demo import free_udp_port
from offboard.flight.outcome import EXIT_NO_VEHICLE, EXIT_OK, EXIT_REFUSED, exit_code, reason_text
from offboard.link import convert
from offboard.link.connection import install_verifier
from offboard.link.session import Phase, Session, SessionSettings
from offboard.protocol import signing
from offboard.protocol.dialect import mavlink
from offboard.protocol.signing import MAX_TIMESTAMP, StreamVerifier, Verdict
from sitl_stub.mavlink import Codec

KEY = hashlib.sha256(b"correct horse battery staple").digest()
WRONG = hashlib.sha256(b"not the passphrase").digest()
NOW = 40_000_000_000_000  # a fixed local signing timestamp (10 µs units): 2027-09


def heartbeat_msg() -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_PX4,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        convert.px4_custom_mode(3),
        mavlink.MAV_STATE_STANDBY,
        3,
    )


def signed(
    key: bytes,
    ts: int,
    link: int = 0,
    sysid: int = 1,
    compid: int = 1,
    msg: mavlink.MAVLink_message | None = None,
) -> bytes:
    """A HEARTBEAT (or msg) from (sysid, compid) signed with key, link id and timestamp ts."""
    tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    tx.signing.secret_key = key
    tx.signing.sign_outgoing = True
    tx.signing.link_id = link
    tx.signing.timestamp = ts
    packet = bytes((msg or heartbeat_msg()).pack(tx))
    assert signing.timestamp(packet) == ts and signing.link_id(packet) == link
    return packet


def unsigned(sysid: int = 1, compid: int = 1) -> bytes:
    return bytes(heartbeat_msg().pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)))


def verifier() -> StreamVerifier:
    return StreamVerifier(KEY, clock=lambda: NOW)


class ControllerParser:
    """The controller's receiving path without a socket: pymavlink decode + our verifier."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.signing.secret_key = KEY
        self.mav.signing.sign_outgoing = True
        self.mav.signing.timestamp = NOW
        self.verifier = install_verifier(self.mav, KEY)
        self.verifier.clock = lambda: max(NOW, int(self.mav.signing.timestamp))

    def accepts(self, packet: bytes) -> bool:
        try:
            self.mav.decode(bytearray(packet))
        except mavlink.MAVError as exc:
            assert "signature" in str(exc).lower()
            return False
        return True


class StubParser:
    """The stub's receiving path: its Codec, the local timestamp pinned to NOW."""

    def __init__(self) -> None:
        self.codec = Codec(key=KEY)
        assert self.codec.verifier is not None
        self.codec._tx.signing.timestamp = NOW
        self.codec.verifier.clock = lambda: max(NOW, int(self.codec._tx.signing.timestamp))

    def accepts(self, packet: bytes) -> bool:
        msg, reason = self.codec.decode(packet)
        assert (msg is None) == (reason is not None)
        return msg is not None

    def reason(self, packet: bytes) -> str | None:
        return self.codec.decode(packet)[1]


SIDES = [ControllerParser, StubParser]


# --- the shared verifier: each rule ---------------------------------------------------------


def test_forged_far_future_packet_does_not_poison_the_stream() -> None:
    v = verifier()
    assert v.check(signed(WRONG, MAX_TIMESTAMP), 1, 1) is Verdict.BAD_SIGNATURE
    assert v.stream_timestamp((0, 1, 1)) is None and v.newest == 0
    assert v.check(signed(KEY, NOW + 1), 1, 1) is Verdict.OK
    assert v.check(signed(WRONG, MAX_TIMESTAMP), 1, 1) is Verdict.BAD_SIGNATURE
    assert v.check(signed(KEY, NOW + 2), 1, 1) is Verdict.OK
    assert v.stream_timestamp((0, 1, 1)) == NOW + 2
    assert v.counts[Verdict.BAD_SIGNATURE] == 2 and v.counts[Verdict.OK] == 2


def test_replayed_and_reordered_packets_are_rejected() -> None:
    v = verifier()
    first, second, third = (signed(KEY, NOW + i) for i in (10, 20, 30))
    assert v.check(first, 1, 1) is Verdict.OK
    assert v.check(first, 1, 1) is Verdict.REPLAYED  # the same packet again
    assert v.check(third, 1, 1) is Verdict.OK
    assert v.check(second, 1, 1) is Verdict.REPLAYED  # older than the stream: reordered
    assert v.stream_timestamp((0, 1, 1)) == NOW + 30


def test_streams_are_per_link_sysid_and_compid() -> None:
    v = verifier()
    assert v.check(signed(KEY, NOW + 100), 1, 1) is Verdict.OK
    # the same timestamp on another link, system or component is another stream
    assert v.check(signed(KEY, NOW + 100, link=1), 1, 1) is Verdict.OK
    assert v.check(signed(KEY, NOW + 100, sysid=2), 2, 1) is Verdict.OK
    assert v.check(signed(KEY, NOW + 100, compid=2), 1, 2) is Verdict.OK
    assert v.streams == 4


def test_a_new_stream_must_be_within_a_minute_of_the_local_timestamp() -> None:
    v = verifier()
    minute = signing.NEW_STREAM_SLACK
    assert v.check(signed(KEY, NOW - minute - 1), 1, 1) is Verdict.TOO_OLD
    assert v.check(signed(KEY, NOW - minute + 1), 1, 1) is Verdict.OK
    # the local timestamp is also the newest accepted one: a genuine far-ahead stream moves it
    assert v.check(signed(KEY, NOW + 10 * minute, sysid=2), 2, 1) is Verdict.OK
    assert v.local_timestamp() == NOW + 10 * minute
    assert v.check(signed(KEY, NOW, sysid=3), 3, 1) is Verdict.TOO_OLD
    # ... but forged far-future packets never do
    w = verifier()
    for sysid in range(1, 20):
        assert w.check(signed(WRONG, MAX_TIMESTAMP, sysid=sysid), sysid, 1) is Verdict.BAD_SIGNATURE
    assert w.local_timestamp() == NOW
    assert w.check(signed(KEY, NOW, sysid=3), 3, 1) is Verdict.OK


def test_unsigned_and_truncated_packets_are_rejected() -> None:
    v = verifier()
    assert v.check(unsigned(), 1, 1) is Verdict.UNSIGNED
    assert v.check(b"", 1, 1) is Verdict.UNSIGNED
    assert v.check(b"\xfd\x00\x01", 1, 1) is Verdict.UNSIGNED  # flag set, no room for a trailer
    assert v.streams == 0


def test_remembered_streams_are_bounded() -> None:
    v = StreamVerifier(KEY, clock=lambda: NOW, max_streams=16)
    for sysid in range(1, 101):
        assert v.check(signed(KEY, NOW + sysid, sysid=sysid), sysid, 1) is Verdict.OK
    assert v.streams == 16


# --- both sides: forged, replayed, reordered, far-future -------------------------------------


@pytest.mark.parametrize("side", SIDES, ids=["controller", "stub"])
def test_each_side_rejects_hostile_packets_and_keeps_accepting_genuine_ones(side) -> None:
    p = side()
    assert not p.accepts(signed(WRONG, MAX_TIMESTAMP))  # forged, far future, the vehicle's stream
    genuine = signed(KEY, NOW + 5)
    assert p.accepts(genuine)
    assert not p.accepts(genuine)  # replayed
    assert not p.accepts(signed(KEY, NOW + 3))  # reordered (older than the stream)
    assert not p.accepts(unsigned())
    assert not p.accepts(signed(WRONG, NOW + 6))  # forged, plausible timestamp
    assert p.accepts(signed(KEY, NOW + 7))


def test_the_stub_names_each_rejection() -> None:
    p = StubParser()
    assert p.reason(signed(WRONG, MAX_TIMESTAMP)) == "bad_signature"
    assert p.reason(signed(KEY, NOW + 5)) is None
    assert p.reason(signed(KEY, NOW + 5)) == "replayed"
    assert p.reason(signed(KEY, NOW - 2 * signing.NEW_STREAM_SLACK, sysid=9)) == "replayed"
    assert p.reason(unsigned()) == "unsigned"


def test_the_controller_advances_its_own_signing_clock_only_on_valid_packets() -> None:
    p = ControllerParser()
    assert not p.accepts(signed(WRONG, MAX_TIMESTAMP))
    assert p.mav.signing.timestamp == NOW
    assert p.accepts(signed(KEY, NOW + 1000))
    assert p.mav.signing.timestamp == NOW + 1000


_forged = st.tuples(
    st.binary(min_size=32, max_size=32).filter(lambda k: k != KEY),
    st.integers(0, MAX_TIMESTAMP),
    st.integers(0, 255),  # link id
    st.sampled_from([1, 2, 255]),  # sysid: mostly the vehicle's
    st.sampled_from([1, 190]),  # compid
)


@pytest.mark.parametrize("side", SIDES, ids=["controller", "stub"])
@settings(max_examples=60, deadline=None)
@given(
    forged=st.lists(_forged, max_size=12),
    link=st.integers(0, 255),
    steps=st.lists(st.integers(1, 10_000), min_size=1, max_size=5),
)
def test_genuine_packets_after_any_forged_sequence_are_accepted(side, forged, link, steps) -> None:
    p = side()
    t = NOW
    for i, (key, ts, flink, sysid, compid) in enumerate(forged):
        assert not p.accepts(signed(key, ts, flink, sysid, compid))
        if i % 3 == 2:  # genuine packets between the forged ones are accepted too
            t += 1
            assert p.accepts(signed(KEY, t, link))
    for step in steps:
        t += step
        assert p.accepts(signed(KEY, t, link))
    # and the stream only ever moved with them
    v = p.verifier if isinstance(p, ControllerParser) else p.codec.verifier
    assert v.stream_timestamp((link, 1, 1)) == t


# --- the live stub ---------------------------------------------------------------------------


def test_live_stub_survives_a_forged_far_future_command_on_our_stream() -> None:
    with stub_thread("--signing-passphrase", "correct horse battery staple") as stub:
        c = Client(stub.local_address[1], key=KEY)
        c.heartbeat()
        assert c.wait_heartbeat() is not None
        forged = signed(
            WRONG,
            MAX_TIMESTAMP,
            link=0,
            sysid=255,
            compid=190,
            msg=mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            ),
        )
        c.raw(forged)
        time.sleep(0.2)
        assert not stub.vehicle.autopilot.armed
        assert c.arm() == mavlink.MAV_RESULT_ACCEPTED  # our genuine stream still gets through
        assert stub.vehicle.autopilot.armed
        assert stub.stats.packets_rejected.get("bad_signature", 0) >= 1
        c.close()


# --- the session's diagnosis ----------------------------------------------------------------


def _bad(packet: bytes, reason: str) -> mavlink.MAVLink_bad_data:
    return mavlink.MAVLink_bad_data(bytearray(packet), reason)


def _decoded(packet: bytes) -> mavlink.MAVLink_message:
    return mavlink.MAVLink(None).decode(bytearray(packet))


def test_forged_packets_beside_verified_ones_are_not_a_key_mismatch() -> None:
    """Genuine signed packets verify (an unconnected GCS, a vehicle whose HEARTBEAT is late):
    forged ones beside them do not make the session say the keys differ."""
    settings_ = SessionSettings(connect_timeout_s=6.0)
    s = Session(0.5, settings_, signing=True)
    s.start(0.0)
    forged = _bad(signed(WRONG, MAX_TIMESTAMP), "Invalid signature (bad_signature)")
    genuine = _decoded(signed(KEY, NOW, sysid=255, compid=190))  # a GCS's heartbeat
    for i in range(70):
        now = 0.1 * i
        s.receive(forged, now)
        if i % 10 == 0:
            s.receive(genuine, now)
        s.poll(now)
    assert s.counters.bad_signatures == 70
    assert exit_code(s.outcome) == EXIT_NO_VEHICLE
    assert "signing keys differ" not in reason_text(s)


def test_only_forged_packets_are_still_a_key_mismatch() -> None:
    s = Session(0.5, SessionSettings(connect_timeout_s=10.0), signing=True)
    s.start(0.0)
    forged = _bad(signed(WRONG, NOW), "Invalid signature (bad_signature)")
    for i in range(40):
        s.receive(forged, 0.1 * i)
        s.poll(0.1 * i)
    assert "signing keys differ" in reason_text(s)


def test_replays_are_counted_apart_and_are_not_a_key_mismatch() -> None:
    s = Session(0.5, SessionSettings(connect_timeout_s=10.0), signing=True)
    s.start(0.0)
    replay = _bad(signed(KEY, NOW), "Invalid signature (replayed)")
    for i in range(40):
        s.receive(replay, 0.1 * i)
        s.poll(0.1 * i)
    assert s.counters.replayed_signatures == 40 and s.counters.bad_signatures == 0
    assert s.phase == Phase.CONNECTING  # still waiting for the vehicle, no refusal yet


def test_a_vehicle_signing_clock_over_a_minute_behind_is_named_not_no_heartbeat() -> None:
    """Our key, but timestamps older than a new stream may be: the refusal says the vehicle's
    signing clock is behind (exit 4), not that no heartbeat came (exit 3)."""
    s = Session(0.5, SessionSettings(connect_timeout_s=4.0), signing=True)
    s.start(0.0)
    stale = _bad(signed(KEY, NOW - 2 * 6_000_000), "Invalid signature (replayed_new_stream)")
    for i in range(60):
        s.receive(stale, 0.1 * i)
        s.poll(0.1 * i)
    assert s.counters.stale_signatures == 60 and s.counters.replayed_signatures == 0
    assert exit_code(s.outcome) == EXIT_REFUSED
    assert "signing clock is behind" in reason_text(s)


# --- end to end: a signed flight with forged far-future HEARTBEATs on our port -----------------


def test_signed_flight_survives_forged_far_future_heartbeats(tmp_path: Path) -> None:
    port = free_udp_port()
    passphrase = "correct horse"
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forged = signed(WRONG, MAX_TIMESTAMP)  # the vehicle's (sysid 1, compid 1, link 0) stream
    vehicle = None
    json_args = ("--json", str(tmp_path / "summary.json"))
    with Fly(port, tmp_path / "log", *json_args, "--signing-passphrase", passphrase,
             "--duration", "3") as fly:  # fmt: skip
        try:
            fly.wait_line("waiting for a vehicle", 60)
            attacker.sendto(forged, ("127.0.0.1", port))  # before the vehicle is there
            vehicle = stub("--connect", f"udpout:127.0.0.1:{port}", "--lockstep",
                           "--signing-passphrase", passphrase)  # fmt: skip
            fly.wait_line("armed", 120)
            attacker.sendto(forged, ("127.0.0.1", port))  # in flight
            fly.proc.wait(240)
        finally:
            attacker.close()
            stop(vehicle)
    text = fly.text
    assert fly.proc.returncode == EXIT_OK, text
    assert "Traceback" not in text
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["failsafe"] is None and s["steps"] > 50, s
    assert s["bad_signatures"] == 2, s  # both forged HEARTBEATs reached us, were rejected
