"""A scripted offboard pilot flying a ``Vehicle`` in-process, lockstep, without sockets.

For the stub's bit-identity tests (the compiled frame against the readable reference) and its
speed benchmark (``tools/stub_speed.py``): arm, OFFBOARD, then one SET_ATTITUDE_TARGET per
telemetry frame from a small hover-and-wiggle law on the frame's LOCAL_POSITION_NED and
ATTITUDE, with optional detours through every path the vehicle has (attitude setpoints,
saturation, hold, land, the offboard-loss failsafe, ground contact, ArduCopter's guided mode,
messages due between frames, setpoints arriving between frames). Deterministic: the vehicle's
generators are seeded from ``Script.seed``.

``fly(script)`` -> ``Flight``: every message the vehicle produced, packed as on the wire (in
order, replies included), the truth.csv rows of the frames, the final counters.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from offboard.protocol import ids
from offboard.protocol.dialect import mavlink as mavlink2
from sitl_stub.vehicle import Vehicle, VehicleOptions

GCS_SYSTEM, GCS_COMPONENT = 255, 190
MASK_RATES = 128  # ignore attitude
MASK_ATTITUDE = 7  # ignore the body rates


@dataclass(frozen=True)
class Script:
    """One scripted flight. Times in s of vehicle time; None = never.

    setpoints: 'rates' or 'attitude'. aggressive: large rate demands (mixer saturation).
    stop_s: the pilot stops answering (offboard loss -> hold -> land -> disarm on the ground).
    land_s / hold_s: MAV_CMD_NAV_LAND / NAV_LOITER_UNLIM sent then. odd_interval_us: an extra
    stream (ATTITUDE_QUATERNION) at that interval, due between frames. late_ticks: setpoints
    are handed to the vehicle this many physics steps after the frame (as with link latency).
    """

    name: str
    personality: str = "px4"
    seed: int = 0
    duration_s: float = 4.0
    setpoints: str = "rates"
    aggressive: bool = False
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0
    process_noise: bool = True
    measurement_noise: bool = True
    stop_s: float | None = None
    land_s: float | None = None
    hold_s: float | None = None
    odd_interval_us: int | None = None
    late_ticks: int = 0
    physics_hz: float = 1000.0


SCRIPTS: tuple[Script, ...] = (
    Script("rates"),
    Script("attitude", seed=1, setpoints="attitude"),
    Script("aggressive", seed=2, aggressive=True),
    Script("wind_gust", seed=3, wind_ned_m_s=(2.0, -1.0, 0.3), gust_m_s=1.0),
    Script("quiet", seed=4, process_noise=False, measurement_noise=False),
    Script("failsafe", seed=5, duration_s=9.0, stop_s=2.0),
    Script("land", seed=6, duration_s=7.0, land_s=2.0),
    Script("hold", seed=7, hold_s=2.0),
    Script("odd_interval_late", seed=8, odd_interval_us=3333, late_ticks=3),
    Script("ardupilot", personality="ardupilot", seed=9),
    Script("ardupilot_attitude", personality="ardupilot", seed=10, setpoints="attitude"),
    Script("ardupilot_timeout", personality="ardupilot", seed=11, duration_s=6.0, stop_s=2.0),
    Script("physics_500hz", seed=12, physics_hz=500.0, aggressive=True),
)
"""Flights that between them take every path of the vehicle's physics step."""


@dataclass
class Flight:
    """What one scripted flight produced."""

    packets: list[bytes] = field(default_factory=list)
    truth: list[list[str]] = field(default_factory=list)
    counters: dict[str, object] = field(default_factory=dict)
    steps: int = 0
    frames: int = 0

    def digest(self) -> str:
        """sha256 over the packets, the truth rows and the counters (hex)."""
        h = hashlib.sha256()
        for p in self.packets:
            h.update(len(p).to_bytes(4, "little"))
            h.update(p)
        for row in self.truth:
            h.update(",".join(row).encode())
            h.update(b"\n")
        h.update(repr(sorted(self.counters.items())).encode())
        return h.hexdigest()


def make_vehicle(script: Script) -> Vehicle:
    """The vehicle of a script, its generators seeded as the server seeds them."""
    opts = VehicleOptions(
        personality=script.personality,
        wind_ned_m_s=script.wind_ned_m_s,
        gust_m_s=script.gust_m_s,
        process_noise=script.process_noise,
        measurement_noise=script.measurement_noise,
        physics_hz=script.physics_hz,
    )
    seeds = np.random.SeedSequence(script.seed).spawn(2)
    return Vehicle(opts, np.random.default_rng(seeds[0]), np.random.default_rng(seeds[1]))


def _from_gcs(msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
    msg._header = mavlink2.MAVLink_header(
        msg.get_msgId(), srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT
    )
    return msg


def _command(command: int, *params: float) -> mavlink2.MAVLink_message:
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    return _from_gcs(mavlink2.MAVLink_command_long_message(1, 1, command, 0, *p))


class Pilot:
    """The scripted offboard program: commands at fixed times, a setpoint per frame."""

    def __init__(self, script: Script) -> None:
        self.s = script
        self.pos = (0.0, 0.0, 0.0)
        self.vel = (0.0, 0.0, 0.0)
        self.att = (0.0, 0.0, 0.0)
        self.done: set[str] = set()

    def observe(self, msg: mavlink2.MAVLink_message) -> None:
        mid = msg.get_msgId()
        if mid == ids.MSG_LOCAL_POSITION_NED:
            self.pos = (msg.x, msg.y, msg.z)
            self.vel = (msg.vx, msg.vy, msg.vz)
        elif mid == ids.MSG_ATTITUDE:
            self.att = (msg.roll, msg.pitch, msg.yaw)

    def commands(self, t_s: float) -> list[mavlink2.MAVLink_message]:
        """The commands due at t_s (each sent once)."""
        s = self.s
        out = []
        ardupilot = s.personality == "ardupilot"
        plan: list[tuple[str, float | None, mavlink2.MAVLink_message]] = [
            ("interval", 0.0 if s.odd_interval_us else None, _command(
                ids.CMD_SET_MESSAGE_INTERVAL, ids.MSG_ATTITUDE_QUATERNION, s.odd_interval_us or 0
            )),
            ("mode", 0.1, _command(ids.CMD_DO_SET_MODE, 1.0, 4.0 if ardupilot else 6.0)),
            ("arm", 0.2, _command(ids.CMD_COMPONENT_ARM_DISARM, 1.0)),
            ("land", s.land_s, _command(ids.CMD_NAV_LAND)),
            ("hold", s.hold_s, _command(ids.CMD_NAV_LOITER_UNLIM)),
        ]  # fmt: skip
        for name, at, msg in plan:
            if at is not None and t_s >= at and name not in self.done:
                self.done.add(name)
                out.append(msg)
        return out

    def setpoint(self, t_s: float, t_ms: int) -> mavlink2.MAVLink_message | None:
        s = self.s
        if s.stop_s is not None and t_s >= s.stop_s:
            return None
        z_sp = -1.5 if t_s > 0.3 else 0.0
        thrust = 0.5 - 0.08 * (z_sp - self.pos[2]) + 0.12 * self.vel[2]
        if s.personality == "ardupilot":
            thrust = 0.5 + 0.3 * math.tanh(0.8 * (self.pos[2] - z_sp))
        thrust = min(1.0, max(0.0, thrust))
        amp = 3.0 if s.aggressive else 0.3
        roll_sp = 0.1 * math.sin(1.7 * t_s) - 0.05 * self.vel[1]
        pitch_sp = 0.08 * math.cos(1.1 * t_s) + 0.05 * self.vel[0]
        rates = (
            amp * math.sin(5.0 * t_s) + 2.0 * (roll_sp - self.att[0]),
            0.5 * amp * math.cos(3.0 * t_s) + 2.0 * (pitch_sp - self.att[1]),
            0.2 * amp * math.sin(2.0 * t_s),
        )
        if s.setpoints == "attitude":
            yaw = 0.3 * math.sin(0.5 * t_s)
            q = _quat(roll_sp + 0.2 * math.sin(2.0 * t_s), pitch_sp, yaw)
            msg = mavlink2.MAVLink_set_attitude_target_message(
                t_ms, 1, 1, MASK_ATTITUDE, q, 0.0, 0.0, 0.0, thrust
            )
        else:
            msg = mavlink2.MAVLink_set_attitude_target_message(
                t_ms, 1, 1, MASK_RATES, [1.0, 0.0, 0.0, 0.0], *rates, thrust
            )
        return _from_gcs(msg)


def _quat(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def fly(script: Script, vehicle: Vehicle | None = None, quiet: bool = True) -> Flight:
    """Fly ``script`` to its duration (lockstep: one answer per frame) -> the Flight.

    quiet: merge the physics-only steps as the server does (``Vehicle.quiet_steps``)."""
    v = vehicle if vehicle is not None else make_vehicle(script)
    pilot = Pilot(script)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    flight = Flight()

    def out(msgs: list[mavlink2.MAVLink_message]) -> None:
        for m in msgs:
            pilot.observe(m)
            flight.packets.append(bytes(m.pack(mav)))

    out(v.start())
    flight.truth.append(v.truth_row())
    end_us = round(script.duration_s * 1e6)
    pending: list[tuple[int, mavlink2.MAVLink_message]] = []
    while v.t_us < end_us:
        t_s = v.t_us / 1e6
        for cmd in pilot.commands(t_s):
            replies, _ = v.handle(cmd)
            out(replies)
        sp = pilot.setpoint(t_s, v.time_boot_ms)
        if sp is not None:
            pending.append((flight.steps + script.late_ticks, sp))
        boundary = False
        while not boundary:
            while pending and pending[0][0] <= flight.steps:
                replies, _ = v.handle(pending.pop(0)[1])
                out(replies)
            n = v.quiet_steps(end_us) if quiet else 0
            if pending:
                n = min(n, pending[0][0] - flight.steps)
            if n > 0:
                flight.steps += v.run_quiet(n)
                continue
            msgs, boundary = v.step()
            flight.steps += 1
            out(msgs)
        flight.frames += 1
        flight.truth.append(v.truth_row())
    a = v.autopilot
    flight.counters = {
        "setpoints_valid": a.counters.setpoints_valid,
        "setpoints_applied": a.counters.setpoints_applied,
        "failsafes": a.counters.failsafes,
        "mode": a.mode_name,
        "armed": a.armed,
        "t_us": v.t_us,
    }
    return flight
