"""The stub answers any spec-following client (issue 11), in-process against the vehicle object:
one COMMAND_ACK per command whatever its params, PING, the parameter protocol, what a ground
station needs, REQUEST_DATA_STREAM, SET_MODE, STATUSTEXT."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offboard.protocol.dialect import mavlink as mavlink2
from sitl_stub import autopilot as ap
from sitl_stub.vehicle import VEHICLE_COMMANDS, Vehicle, VehicleOptions

NAN, INF = math.nan, math.inf
VALUES = (0.0, 1.0, -1.0, NAN, INF, -INF, 3e38, 70000.0, float(2**31))
UNKNOWN = (0, 16, 22, 31337, 65535)  # not handled by either personality
M = mavlink2


def make_vehicle(personality: str = "px4", **kw: object) -> Vehicle:
    ss = np.random.SeedSequence(11).spawn(2)
    opts = VehicleOptions(personality=personality, **kw)  # type: ignore[arg-type]
    v = Vehicle(opts, np.random.default_rng(ss[0]), np.random.default_rng(ss[1]))
    v.start()
    return v


def gcs(msg: M.MAVLink_message, sysid: int = 255, compid: int = 190) -> M.MAVLink_message:
    msg._header = M.MAVLink_header(msg.get_msgId(), srcSystem=sysid, srcComponent=compid)
    return msg


def command_long(command: int, p: tuple[float, ...]) -> M.MAVLink_message:
    return gcs(M.MAVLink_command_long_message(1, 1, command, 0, *p))


def command_int(command: int, p: tuple[float, ...]) -> M.MAVLink_message:
    def i32(x: float) -> int:
        return int(max(-(2**31), min(2**31 - 1, x))) if math.isfinite(x) else 0

    return gcs(
        M.MAVLink_command_int_message(1, 1, 0, command, 0, 0, *p[:4], i32(p[4]), i32(p[5]), p[6])
    )


def acks(replies: list[M.MAVLink_message]) -> list[M.MAVLink_message]:
    return [r for r in replies if r.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_ACK]


def packable(replies: list[M.MAVLink_message]) -> None:
    """Every reply packs (no field out of its wire range)."""
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    for r in replies:
        r.pack(mav)


def handled(personality: str) -> list[int]:
    v = make_vehicle(personality)
    return sorted(v.commands)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_every_command_gets_exactly_one_ack_for_any_params(personality: str) -> None:
    """Every handled command id plus unknown ones x each param in turn over VALUES (the rest
    NaN, then 0), as COMMAND_LONG and COMMAND_INT: one ACK, for that command, to the sender."""
    v = make_vehicle(personality)
    commands = [*handled(personality), *UNKNOWN]
    assert set(VEHICLE_COMMANDS) <= set(commands)
    n = 0
    for command, slot, value, rest, build in itertools.product(
        commands, range(7), VALUES, (NAN, 0.0), (command_long, command_int)
    ):
        p = [rest] * 7
        p[slot] = value
        replies, _reason = v.handle(build(command, tuple(p)))
        got = acks(replies)
        assert len(got) == 1, (command, p, replies)
        assert got[0].command == command
        assert (got[0].target_system, got[0].target_component) == (255, 190)
        if command in UNKNOWN:
            assert got[0].result == ap.UNSUPPORTED
        packable(replies)
        n += 1
        if n % 50 == 0:
            v.step()
    assert n == len(commands) * 7 * len(VALUES) * 2 * 2
    # still alive: it steps, streams and answers
    for _ in range(20):
        v.step()
    replies, _ = v.handle(command_long(M.MAV_CMD_REQUEST_MESSAGE, (0.0, *[NAN] * 6)))
    assert acks(replies)[0].result == ap.ACCEPTED


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_nan_in_unused_params_is_default_and_used_ones_are_checked(personality: str) -> None:
    v = make_vehicle(personality)
    nan6 = (NAN,) * 6
    # arming with param1 = 1 and every other param NaN (what SDKs send): accepted on the ground
    mode = 20.0 if personality == "ardupilot" else 4.0
    sub = NAN if personality == "ardupilot" else 3.0
    result = acks(v.handle(command_long(M.MAV_CMD_DO_SET_MODE, (1.0, mode, sub, *nan6[:4])))[0])
    assert result[0].result == ap.ACCEPTED
    result = acks(v.handle(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, *nan6)))[0])
    assert result[0].result == ap.ACCEPTED and v.autopilot.armed
    for bad in (NAN, INF, 3e38, 70000.0, -1.0):
        (ack,) = acks(v.handle(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, (bad, *nan6)))[0])
        assert ack.result == ap.DENIED, bad
    # inf in an optional param that is used (force) is DENIED, NaN there is the default
    (ack,) = acks(v.handle(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, INF, *nan6[:5])))[0])
    assert ack.result == ap.DENIED and v.autopilot.armed
    # GET_MESSAGE_INTERVAL(70000): the id does not fit MESSAGE_INTERVAL's uint16: DENIED, no crash
    replies, _ = v.handle(command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, (70000.0, *nan6)))
    assert [r.get_type() for r in replies] == ["COMMAND_ACK"] and replies[0].result == ap.DENIED
    for iv in (float(2**31), 3e38, INF):
        (ack,) = acks(
            v.handle(command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, (32.0, iv, *nan6[:5])))[0]
        )
        assert ack.result == ap.DENIED


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(["px4", "ardupilot"]),
    st.lists(
        st.tuples(
            st.one_of(
                st.sampled_from([400, 176, 21, 17, 20, 410, 510, 511, 512, 520]),
                st.integers(0, 65535),
            ),
            st.lists(
                st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=7, max_size=7
            ),
            st.booleans(),
        ),
        min_size=1,
        max_size=30,
    ),
)
def test_fuzzed_commands_get_one_ack_each(personality: str, cmds: list) -> None:
    v = make_vehicle(personality)
    for command, p, as_int in cmds:
        build = command_int if as_int else command_long
        replies, _ = v.handle(build(command, tuple(p)))
        got = acks(replies)
        assert len(got) == 1 and got[0].command == command
        packable(replies)
        v.step()
    v.step()


def test_ping_is_answered_to_the_sender_with_its_seq_and_time() -> None:
    v = make_vehicle()
    replies, reason = v.handle(gcs(M.MAVLink_ping_message(123456789, 42, 0, 0), 200, 7))
    assert reason is None and len(replies) == 1
    r = replies[0]
    assert r.get_type() == "PING" and (r.time_usec, r.seq) == (123456789, 42)
    assert (r.target_system, r.target_component) == (200, 7)
    # a PING addressed to the vehicle is an answer to its own ping: not answered
    assert v.handle(gcs(M.MAVLink_ping_message(1, 2, 1, 1)))[0] == []


@pytest.mark.parametrize(
    ("personality", "names"),
    [
        ("px4", {"MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_LAND_SPEED"}),
        ("ardupilot", {"MOT_THST_HOVER", "GUID_OPTIONS", "GUID_TIMEOUT", "LAND_SPEED"}),
    ],
)
def test_parameter_protocol(personality: str, names: set[str]) -> None:
    v = make_vehicle(personality)
    listing, _ = v.handle(gcs(M.MAVLink_param_request_list_message(1, 1)))
    assert all(m.get_type() == "PARAM_VALUE" for m in listing)
    count = listing[0].param_count
    assert [m.param_index for m in listing] == list(range(count))
    assert {m.param_count for m in listing} == {count}
    got = {m.param_id: m for m in listing}
    assert names <= set(got)
    for name, m in got.items():
        by_name, _ = v.handle(gcs(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1)))
        by_index, _ = v.handle(gcs(M.MAVLink_param_request_read_message(1, 1, b"", m.param_index)))
        assert by_name[0].param_id == by_index[0].param_id == name
        assert by_name[0].param_value == m.param_value
    assert v.handle(gcs(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))) == (
        [],
        "unknown_param",
    )
    assert v.handle(gcs(M.MAVLink_param_request_read_message(1, 1, b"", count)))[0] == []
    hover = "MOT_THST_HOVER" if personality == "ardupilot" else "MPC_THR_HOVER"
    assert got[hover].param_value == pytest.approx(v.p.hover_thrust, abs=1e-6)


def test_param_set_changes_the_offboard_loss_timeout() -> None:
    v = make_vehicle()
    for bad in (NAN, INF, -1.0, 1e6):
        (reply,), reason = v.handle(
            gcs(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", bad, 9))
        )
        assert reason == "bad_param_value" and reply.param_value == 1.0
    (reply,), reason = v.handle(gcs(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 3.5, 9)))
    assert reason is None and reply.param_id == "COM_OF_LOSS_T" and reply.param_value == 3.5
    assert v.autopilot.p.offboard_loss_timeout_s == 3.5
    # read only: the hover thrust comes from the vehicle model
    (reply,), reason = v.handle(gcs(M.MAVLink_param_set_message(1, 1, b"MPC_THR_HOVER", 0.3, 9)))
    assert reason == "read_only_param" and reply.param_value != pytest.approx(0.3)
    # the failsafe now waits 3.5 s: armed in OFFBOARD, setpoints stop, still OFFBOARD at 3 s
    sp = gcs(M.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.2))
    for _ in range(30):
        v.handle(sp)
        for _ in range(50):
            v.step()
    v.handle(command_long(M.MAV_CMD_DO_SET_MODE, (1.0, 6.0, 0.0, 0, 0, 0, 0)))
    assert (
        acks(v.handle(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (0.0,) * 6))[0])[
            0
        ].result
        == ap.ACCEPTED
    )
    for _ in range(3000):
        v.step()
    assert v.autopilot.mode_name == "OFFBOARD" and v.autopilot.counters.failsafes == 0
    for _ in range(600):
        v.step()
    assert v.autopilot.counters.failsafes == 1


def test_what_a_ground_station_needs() -> None:
    v = make_vehicle(home_lat_deg=-35.0, home_lon_deg=149.0, home_alt_m=584.0)
    seen: dict[str, M.MAVLink_message] = {}
    for _ in range(2100):
        for m in v.step()[0]:
            seen[m.get_type()] = m
    for name in (
        "GLOBAL_POSITION_INT",
        "GPS_RAW_INT",
        "HOME_POSITION",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "HEARTBEAT",
    ):
        assert name in seen, name
    g = seen["GLOBAL_POSITION_INT"]
    assert abs(g.lat - -350_000_000) < 10 and abs(g.lon - 1_490_000_000) < 10
    assert abs(g.alt - 584_000) < 100 and abs(g.relative_alt) < 100
    assert seen["HOME_POSITION"].latitude == -350_000_000
    assert seen["GPS_RAW_INT"].fix_type == 3
    s = seen["SYS_STATUS"]
    assert s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert seen["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    replies, _ = v.handle(command_long(M.MAV_CMD_REQUEST_MESSAGE, (148.0, *[NAN] * 6)))
    (version,) = [r for r in replies if r.get_type() == "AUTOPILOT_VERSION"]
    for cap in (
        M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
        M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
    ):
        assert version.capabilities & cap
    # the pre-arm bit follows --prearm-s, and arming waits for it
    late = make_vehicle(autopilot=ap.AutopilotParams(prearm_s=1.0))
    status = late.build(M.MAVLINK_MSG_ID_SYS_STATUS)
    assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    (ack,) = acks(late.handle(command_long(400, (1.0,) + (NAN,) * 6))[0])
    assert ack.result == ap.TEMPORARILY_REJECTED


def test_statustext_on_mode_and_arming_changes() -> None:
    v = make_vehicle()
    replies, _ = v.handle(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (NAN,) * 6))
    texts = [r.text for r in replies if r.get_type() == "STATUSTEXT"]
    assert any("Armed" in t for t in texts)
    replies, _ = v.handle(command_long(M.MAV_CMD_NAV_LAND, (NAN,) * 7))
    texts = [r.text for r in replies if r.get_type() == "STATUSTEXT"]
    assert texts == ["Mode: AUTO.LAND"]


def test_message_intervals_and_request_data_stream() -> None:
    v = make_vehicle()

    def count(seconds: float) -> dict[str, int]:
        n: dict[str, int] = {}
        for _ in range(round(seconds * 1000)):
            for m in v.step()[0]:
                n[m.get_type()] = n.get(m.get_type(), 0) + 1
        return n

    v.handle(gcs(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 0, 0)))
    assert "LOCAL_POSITION_NED" not in count(0.5) and "GLOBAL_POSITION_INT" not in count(0.1)
    v.handle(gcs(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 10, 1)))
    n = count(1.0)
    assert 9 <= n["LOCAL_POSITION_NED"] <= 11 and 9 <= n["GLOBAL_POSITION_INT"] <= 11
    (ack,) = acks(v.handle(command_long(511, (33.0, 50_000.0, *[NAN] * 5)))[0])
    assert ack.result == ap.ACCEPTED and 19 <= count(1.0)["GLOBAL_POSITION_INT"] <= 21
    replies, _ = v.handle(command_long(510, (33.0, *[NAN] * 6)))
    (iv,) = [r for r in replies if r.get_type() == "MESSAGE_INTERVAL"]
    assert (iv.message_id, iv.interval_us) == (33, 50_000)


def test_set_mode_message_is_acked_like_each_autopilot() -> None:
    px4 = make_vehicle()
    replies, _ = px4.handle(gcs(M.MAVLink_set_mode_message(1, 1, 4 << 16 | 6 << 24)))
    assert acks(replies)[0].command == 176 and px4.autopilot.mode_name == "AUTO.LAND"
    apm = make_vehicle("ardupilot")
    replies, _ = apm.handle(gcs(M.MAVLink_set_mode_message(1, 1, 20)))
    (ack,) = acks(replies)
    assert (ack.command, ack.result) == (11, ap.ACCEPTED)
    assert apm.autopilot.mode_name == "GUIDED_NOGPS"
    (ack,) = acks(apm.handle(gcs(M.MAVLink_set_mode_message(1, 1, 99)))[0])
    assert ack.result == ap.FAILED and apm.autopilot.mode_name == "GUIDED_NOGPS"
