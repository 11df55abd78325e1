"""MAVLink 2 signing: the stub signs what it sends and rejects unsigned, wrong-key, replayed."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path

import pytest
from stub_helpers import Client, mav, stub_thread

from sitl_stub.server import Server

PASSPHRASE = "correct horse battery staple"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()


@pytest.fixture
def stub() -> Iterator[Server]:
    with stub_thread("--signing-passphrase", PASSPHRASE) as server:
        yield server


def test_signed_client_is_served_and_replies_are_signed(stub: Server) -> None:
    c = Client(stub.local_address[1], key=KEY)
    c.heartbeat()
    hb = c.wait_heartbeat()
    assert hb is not None and hb._signed  # pymavlink verified the vehicle's signature
    assert c.arm() == mav.MAV_RESULT_ACCEPTED
    assert stub.vehicle.autopilot.armed
    c.close()


def test_unsigned_and_wrong_key_are_rejected(stub: Server) -> None:
    port = stub.local_address[1]
    unsigned = Client(port)
    assert unsigned.arm(timeout=0.3, retries=2) is None
    wrong = Client(port, key=hashlib.sha256(b"not the passphrase").digest(), compid=191)
    assert wrong.arm(timeout=0.3, retries=2) is None
    assert not stub.vehicle.autopilot.armed
    rejected = stub.stats.packets_rejected
    assert rejected.get("unsigned", 0) >= 2 and rejected.get("bad_signature", 0) >= 2
    unsigned.close()
    wrong.close()


def test_replayed_packets_are_rejected(stub: Server) -> None:
    c = Client(stub.local_address[1], key=KEY)
    c.heartbeat()
    packet = c.mav.command_long_encode(
        1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    ).pack(c.mav)
    c.raw(packet)
    ack = c.recv("COMMAND_ACK")
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    assert c.arm(False) == mav.MAV_RESULT_ACCEPTED  # disarm, then replay the arm
    c.raw(packet)
    assert c.recv("COMMAND_ACK", timeout=0.5) is None
    assert not stub.vehicle.autopilot.armed
    assert stub.stats.packets_rejected.get("replayed", 0) == 1
    c.close()


def test_signing_key_file(tmp_path: Path) -> None:
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(bytes(range(32)))
    with stub_thread("--signing-key", str(key_file)) as srv:
        good = Client(srv.local_address[1], key=bytes(range(32)))
        assert good.arm() == mav.MAV_RESULT_ACCEPTED
        bad = Client(srv.local_address[1], key=KEY, compid=191)
        assert bad.arm(False, timeout=0.3, retries=1) is None
        assert srv.vehicle.autopilot.armed
        good.close()
        bad.close()
