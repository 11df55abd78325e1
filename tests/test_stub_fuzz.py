"""Fuzzing the stub: random and mutated packets never crash it nor change its state."""

from __future__ import annotations

import math
import os
import socket
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stub_helpers import Client, mav, stub_thread

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink2

from sitl_stub.__main__ import build_parser, options_from_args
from sitl_stub.server import Server

_packer = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)


def _pack(msg: mavlink2.MAVLink_message) -> bytes:
    return bytes(msg.pack(_packer))


# Valid packets that would change the vehicle's state if they got through intact.
BASES = [
    _pack(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)),  # arm
    _pack(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0)),
    _pack(mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 1, 3, 0, 0, 0, 0, 0)),  # POSCTL
    _pack(mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0)),  # LAND
    _pack(mavlink2.MAVLink_command_int_message(1, 1, 0, 400, 0, 0, 1, 0, 0, 0, 0, 0, 0)),
    _pack(mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 1.0)),
    _pack(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)),
]


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    """A state-changing packet with one corruption CRC-16 always detects (a burst of at most
    16 bits), or truncated, or cut and glued to garbage."""
    base = bytearray(draw(st.sampled_from(BASES)))
    kind = draw(st.sampled_from(["byte", "burst", "truncate", "glue"]))
    if kind in ("byte", "burst"):
        i = draw(st.integers(1, len(base) - 1))  # the magic byte is not covered by the CRC
        base[i] ^= draw(st.integers(1, 255))
        if kind == "burst" and i + 1 < len(base):
            base[i + 1] ^= draw(st.integers(0, 255))
        return bytes(base)
    cut = draw(st.integers(0, len(base) - 1))
    if kind == "truncate":
        return bytes(base[:cut])
    return draw(st.binary(max_size=20)) + bytes(base[:cut]) + draw(st.binary(max_size=20))


datagrams = st.one_of(st.binary(min_size=0, max_size=300), mutated())


def _idle_server() -> Server:
    """A stub (not running) whose datagram handler is called directly."""
    args = build_parser().parse_args(["--connect", "udpin:127.0.0.1:0", "--seed", "3"])
    return Server(*options_from_args(args))


def _state(srv: Server) -> tuple[object, ...]:
    a = srv.vehicle.autopilot
    return (
        a.armed,
        a.mode_name,
        a.failsafe,
        a.counters.setpoints_valid,
        tuple(srv.vehicle.plant.s.tolist()),
    )


@pytest.fixture(scope="module")
def idle() -> Iterator[Server]:
    srv = _idle_server()
    srv._start_clock()
    yield srv
    srv.finish()


PEER = ("127.0.0.1", 9)  # discard port: replies go nowhere


@settings(
    max_examples=600,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=datagrams)
def test_fuzzed_datagrams_are_counted_and_change_nothing(idle: Server, data: bytes) -> None:
    before = _state(idle)
    received = idle.stats.packets_received
    rejected = sum(idle.stats.packets_rejected.values())
    idle._process_datagram(data, PEER, answer=False)
    assert _state(idle) == before
    new = idle.stats.packets_received - received
    assert sum(idle.stats.packets_rejected.values()) - rejected <= new
    if data:
        assert new >= 1  # every non-empty datagram leaves a trace in the counters


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(
    max_examples=300,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    thrust=finite_or_not,
    rates=st.tuples(finite_or_not, finite_or_not, finite_or_not),
    q=st.tuples(finite_or_not, finite_or_not, finite_or_not, finite_or_not),
    mask=st.sampled_from([0, 7, 128, 128 | 64, 255]),
)
def test_setpoint_fields_are_validated(
    idle: Server, thrust: float, rates: tuple[float, ...], q: tuple[float, ...], mask: int
) -> None:
    """Valid packets with NaN/inf/huge fields: counted as rejected, never applied."""
    msg = mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust)
    a = idle.vehicle.autopilot
    valid_before = a.counters.setpoints_valid
    rejected_before = dict(idle.stats.packets_rejected)
    idle._process_datagram(_pack(msg), PEER, answer=False)
    used = [thrust, *rates] + (list(q) if not mask & 128 else [])
    finite = all(math.isfinite(v) for v in used)
    ok = not mask & 64 and finite and 0.0 <= thrust <= 1.0
    if ok and not mask & 128:
        ok = 0.5 <= float(np.linalg.norm(q)) <= 1.5
    assert (a.counters.setpoints_valid == valid_before + 1) == ok
    if not ok:
        assert sum(idle.stats.packets_rejected.values()) == sum(rejected_before.values()) + 1
    if not finite and not mask & 64:
        assert idle.stats.packets_rejected["non_finite"] == rejected_before.get("non_finite", 0) + 1
    sp = a.last_setpoint
    if sp is not None:
        assert 0.0 <= sp.thrust <= 1.0
        assert sp.rates_frd_rad_s is None or np.all(np.isfinite(sp.rates_frd_rad_s))
        assert sp.q_wxyz is None or np.all(np.isfinite(sp.q_wxyz))
    assert not a.armed


@pytest.fixture(scope="module")
def live() -> Iterator[Server]:
    with stub_thread("--seed", "4") as srv:
        yield srv


@settings(
    max_examples=150,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.lists(datagrams, min_size=1, max_size=5))
def test_fuzz_over_udp_leaves_the_vehicle_running(live: Server, data: list[bytes]) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for d in data:
            sock.sendto(d, live.local_address)
    finally:
        sock.close()
    a = live.vehicle.autopilot
    assert not a.armed and a.mode_name == "AUTO.LOITER" and a.counters.setpoints_valid == 0


def _bad_datagrams(rng: np.random.Generator) -> list[bytes]:
    """Garbage, packets with a flipped byte (bad CRC) and cut packets: 120 datagrams."""
    out = [
        bytes(rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8)) for _ in range(40)
    ]
    for k in range(40):
        base = bytearray(BASES[k % len(BASES)])
        base[int(rng.integers(10, len(base) - 1))] ^= 0x5A
        out.append(bytes(base))
        out.append(bytes(BASES[k % len(BASES)][: int(rng.integers(3, 10))]))
    return out


def test_after_the_udp_fuzz_it_still_answers(live: Server) -> None:
    # Its own fuzz first: with pytest-xdist this test may not share a process with the one above.
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for d in _bad_datagrams(np.random.default_rng(11)):
            sock.sendto(d, live.local_address)
    finally:
        sock.close()
    c = Client(live.local_address[1])
    assert c.command(mav.MAV_CMD_REQUEST_MESSAGE, 148) == mav.MAV_RESULT_ACCEPTED
    assert c.wait_heartbeat() is not None
    assert live.vehicle.plant.on_ground and not live.vehicle.autopilot.armed
    rejected = live.stats.packets_rejected
    assert sum(rejected.values()) > 50
    assert {"garbage", "bad_crc", "truncated"} <= set(rejected)
    c.close()
