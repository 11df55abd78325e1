"""The stub on the wire (loopback UDP, pymavlink client): identity, commands, streams, OFFBOARD."""

from __future__ import annotations

import itertools
import statistics
import threading
import time
from collections.abc import Iterator

import pytest
from stub_helpers import LOITER, OFFBOARD, Client, mav, stub_thread

from sitl_stub.server import Server

ACCEPTED = mav.MAV_RESULT_ACCEPTED


@pytest.fixture
def stub() -> Iterator[Server]:
    with stub_thread("--seed", "1") as server:
        yield server


@pytest.fixture
def client(stub: Server) -> Iterator[Client]:
    c = Client(stub.local_address[1])
    c.heartbeat()
    yield c
    c.close()


class Streamer:
    """A second program streaming setpoints at 20 Hz from its own socket (a background thread)."""

    def __init__(self, port: int, thrust: float = 0.0, mask: int = 128) -> None:
        self.client = Client(port, compid=191)
        self.thrust, self.mask = thrust, mask
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.client.setpoint(self.thrust, mask=self.mask)
            self._stop.wait(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.client.close()


def test_heartbeat_identity_and_mode_encoding(stub: Server, client: Client) -> None:
    hb = client.wait_heartbeat()
    assert hb is not None
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2
    assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == LOITER and hb.system_status == mav.MAV_STATE_STANDBY
    assert client.arm() == ACCEPTED
    hb = client.wait_heartbeat(pred=lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None and hb.system_status == mav.MAV_STATE_ACTIVE
    streamer = Streamer(stub.local_address[1])
    try:
        time.sleep(1.2)
        assert client.set_mode(6) == ACCEPTED
        hb = client.wait_heartbeat(pred=lambda m: m.custom_mode == OFFBOARD)
        assert hb is not None and hb.custom_mode == 393216
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        streamer.close()
    assert client.set_mode(4, 3) == ACCEPTED
    assert client.wait_heartbeat(pred=lambda m: m.custom_mode == LOITER) is not None
    assert client.set_mode(3) == ACCEPTED
    assert client.wait_heartbeat(pred=lambda m: m.custom_mode == 3 << 16) is not None


def test_every_command_gets_an_ack(stub: Server, client: Client) -> None:
    c = mav
    expected = [
        ((c.MAV_CMD_COMPONENT_ARM_DISARM, 1), ACCEPTED),
        ((c.MAV_CMD_COMPONENT_ARM_DISARM, 0), ACCEPTED),
        ((c.MAV_CMD_COMPONENT_ARM_DISARM, 5), c.MAV_RESULT_DENIED),
        ((c.MAV_CMD_DO_SET_MODE, 1, 6), c.MAV_RESULT_TEMPORARILY_REJECTED),  # no setpoints
        ((c.MAV_CMD_DO_SET_MODE, 1, 1), c.MAV_RESULT_DENIED),  # MANUAL, no RC
        ((c.MAV_CMD_DO_SET_MODE, 1, 42), c.MAV_RESULT_DENIED),
        ((c.MAV_CMD_DO_SET_MODE, 1, 4, 3), ACCEPTED),
        ((c.MAV_CMD_NAV_LAND,), c.MAV_RESULT_DENIED),  # disarmed
        ((c.MAV_CMD_NAV_LOITER_UNLIM,), ACCEPTED),
        ((c.MAV_CMD_REQUEST_MESSAGE, 148), ACCEPTED),
        ((c.MAV_CMD_REQUEST_MESSAGE, 242), ACCEPTED),
        ((c.MAV_CMD_REQUEST_MESSAGE, 9999), c.MAV_RESULT_DENIED),
        ((c.MAV_CMD_SET_MESSAGE_INTERVAL, 31, 100000), ACCEPTED),
        ((c.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100000), c.MAV_RESULT_DENIED),
        ((c.MAV_CMD_GET_MESSAGE_INTERVAL, 32), ACCEPTED),
        ((c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1), ACCEPTED),
        ((c.MAV_CMD_NAV_TAKEOFF,), c.MAV_RESULT_UNSUPPORTED),
        ((c.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1), c.MAV_RESULT_UNSUPPORTED),
        ((31337,), c.MAV_RESULT_UNSUPPORTED),
    ]
    for (command, *params), result in expected:
        assert client.command(command, *params) == result, (command, params)
    # COMMAND_INT is answered as well
    client.mav.command_int_send(1, 1, 0, c.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = client.recv("COMMAND_ACK")
    assert ack is not None and ack.command == c.MAV_CMD_NAV_LOITER_UNLIM and ack.result == ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190
    # a command for another system is not ours: no ACK, counted
    assert (
        client.command(c.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(2, 1), timeout=0.3, retries=1)
        is None
    )
    assert stub.stats.packets_rejected.get("other_target", 0) >= 1
    assert not stub.vehicle.autopilot.armed


def test_request_message_sends_it(stub: Server, client: Client) -> None:
    assert client.command(mav.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED
    v = client.recv("AUTOPILOT_VERSION")
    assert v is not None and v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    client.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
    home = client.recv("HOME_POSITION")
    assert home is not None and home.latitude != 0 and (home.x, home.y, home.z) == (0, 0, 0)
    ext = client.recv("EXTENDED_SYS_STATE", timeout=3)
    assert ext is not None and ext.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert client.recv("SYS_STATUS", timeout=3) is not None


def _spacing_ms(client: Client, kind: str, count: int = 40) -> float:
    """Median spacing of time_boot_ms between consecutive messages of one kind (sim time)."""
    stamps: list[int] = []
    end = time.monotonic() + 10
    while len(stamps) < count and time.monotonic() < end:
        m = client.recv(kind, timeout=2)
        if m is not None:
            stamps.append(m.time_boot_ms)
    assert len(stamps) == count, f"only {len(stamps)} {kind}"
    return statistics.median(b - a for a, b in itertools.pairwise(stamps))


def test_message_interval_changes_are_measured(stub: Server, client: Client) -> None:
    assert _spacing_ms(client, "ATTITUDE") == 10  # --rate-hz 100 by default
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 4000) == ACCEPTED  # 250 Hz
    client.recv("ATTITUDE")
    assert _spacing_ms(client, "ATTITUDE") == 4
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 20000) == ACCEPTED  # 50 Hz
    client.recv("LOCAL_POSITION_NED")
    assert _spacing_ms(client, "LOCAL_POSITION_NED", 20) == 20
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 200000) == ACCEPTED  # 5 Hz HB
    client.recv("HEARTBEAT")
    stamps = []
    for _ in range(4):
        hb = client.recv("HEARTBEAT")
        lpn = client.recv("LOCAL_POSITION_NED")
        stamps.append(lpn.time_boot_ms)
        assert hb is not None
    assert max(b - a for a, b in itertools.pairwise(stamps)) <= 260
    client.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, 30)
    mi = client.recv("MESSAGE_INTERVAL")
    assert mi is not None and mi.message_id == 30 and mi.interval_us == 4000
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == ACCEPTED  # stop
    time.sleep(0.1)
    while client.recv("ATTITUDE", timeout=0.3) is not None:
        pass  # those already on their way
    assert client.recv("ATTITUDE", timeout=1.0) is None
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0) == ACCEPTED  # default
    client.recv("ATTITUDE")
    assert _spacing_ms(client, "ATTITUDE") == 10


def test_offboard_denied_without_a_stream_and_accepted_with_one(
    stub: Server, client: Client
) -> None:
    port = stub.local_address[1]
    assert client.set_mode(6) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    # a stream that ignores thrust is no proof of life
    bad = Streamer(port, mask=128 | 64)
    try:
        time.sleep(1.2)
        assert client.set_mode(6) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    finally:
        bad.close()
    assert stub.stats.packets_rejected.get("thrust_ignored", 0) >= 10
    good = Streamer(port)
    try:
        time.sleep(1.2)
        assert client.set_mode(6) == ACCEPTED
        assert client.arm() == ACCEPTED  # arming in OFFBOARD with the stream alive
        assert client.wait_heartbeat(pred=lambda m: m.custom_mode == OFFBOARD) is not None
    finally:
        good.close()
    # the stream stopped: offboard loss while armed on the ground -> failsafe -> disarmed
    hb = client.wait_heartbeat(timeout=8, pred=lambda m: not m.base_mode & 128)
    assert hb is not None and hb.custom_mode != OFFBOARD
    assert stub.vehicle.autopilot.counters.failsafes == 1


def test_arming_rules_on_the_wire(stub: Server, client: Client) -> None:
    assert client.arm() == ACCEPTED
    assert client.arm() == ACCEPTED
    assert client.arm(False) == ACCEPTED  # on the ground
    assert client.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 6) == ACCEPTED  # AUTO.LAND, disarmed
    assert client.arm() == mav.MAV_RESULT_DENIED  # not in LAND
    assert client.set_mode(4, 3) == ACCEPTED
    assert client.arm() == ACCEPTED
