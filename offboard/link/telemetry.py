"""Observation assembly: a pure function of the received message sequence. No I/O, no clock.

``offboard fly`` feeds every received message here, in order; ``offboard replay`` feeds the
messages of a tlog in the same order and gets the same observations and the same
``control_active`` flags, which is what lets a replay reproduce a flight command for command.

Rules (documented in docs/flying.md):
- the autopilot is the first HEARTBEAT from component 1 with a non-zero system id and an
  autopilot other than MAV_AUTOPILOT_INVALID (or the given system id); other systems are ignored;
- each LOCAL_POSITION_NED from it with a time_boot_ms newer than the last one and a finite
  position is a new sample, paired with the latest ATTITUDE (when within 0.2 s of it);
  duplicates, older ones and non-finite ones are skipped;
- ``control_active`` is true while the latest autopilot HEARTBEAT reports the offboard mode
  (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS) and armed: the controller runs on the samples that
  arrive while it is true, hover is sent otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from offboard.interfaces import Observation
from offboard.link import convert
from offboard.protocol import ids


@dataclass
class VehicleState:
    """What the autopilot's HEARTBEAT and EXTENDED_SYS_STATE last said."""

    system_id: int
    component_id: int
    autopilot: int
    kind: str | None  # convert.PX4, convert.ARDUPILOT or None
    vehicle_type: int = 0
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    landed_state: int | None = None
    heartbeats: int = 0
    signed: bool = False  # its packets carry a MAVLink 2 signature

    @property
    def armed(self) -> bool:
        return convert.is_armed(self.base_mode)

    @property
    def offboard(self) -> bool:
        return convert.is_offboard_mode(self.kind, self.custom_mode)

    @property
    def mode(self) -> str:
        return convert.mode_name(self.kind, self.custom_mode)

    @property
    def autopilot_name(self) -> str:
        return {convert.PX4: "PX4", convert.ARDUPILOT: "ArduPilot"}.get(
            self.kind or "", f"autopilot type {self.autopilot}"
        )


def is_autopilot_heartbeat(msg: Any, system_id: int | None = None) -> bool:
    """A HEARTBEAT that comes from an autopilot (compid 1, real autopilot, non-zero sysid)."""
    if msg.get_type() != "HEARTBEAT":
        return False
    sysid = msg.get_srcSystem()
    if system_id is not None and sysid != system_id:
        return False
    return ids.is_autopilot(sysid, msg.get_srcComponent(), msg.autopilot, msg.type)


class TelemetryAssembler:
    """Turns the received message sequence into observations and the vehicle's state."""

    def __init__(self, system_id: int | None = None, max_attitude_age_s: float = 0.2) -> None:
        self.system_id = system_id
        self.max_attitude_age_s = max_attitude_age_s
        self.vehicle: VehicleState | None = None
        self.attitude: Any | None = None
        self.last_position: Any | None = None
        self.last_observation: Observation | None = None
        self.samples = 0
        self.skipped_samples = 0  # duplicates or older than the last
        self.bad_samples = 0  # non-finite position: not a sample
        self.last_statustext: str | None = None
        self.attitudes = 0  # ATTITUDE messages from the vehicle
        self._attitude_span_ms: tuple[int, int] | None = None  # first, last time_boot_ms

    @property
    def attitude_rate_hz(self) -> float | None:
        """ATTITUDE messages per second of vehicle time (time_boot_ms), None below 2."""
        span = self._attitude_span_ms
        if span is None or self.attitudes < 2 or span[1] <= span[0]:
            return None
        return (self.attitudes - 1) / ((span[1] - span[0]) * 1e-3)

    @property
    def control_active(self) -> bool:
        v = self.vehicle
        return v is not None and v.offboard and v.armed

    def _from_vehicle(self, msg: Any) -> bool:
        v = self.vehicle
        return (
            v is not None
            and msg.get_srcSystem() == v.system_id
            and msg.get_srcComponent() == v.component_id
        )

    def feed(self, msg: Any) -> Observation | None:
        """Consume one decoded message; return the new Observation when it is a new sample."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._heartbeat(msg)
            return None
        if not self._from_vehicle(msg):
            return None
        if kind == "ATTITUDE":
            self.attitude = msg
            self.attitudes += 1
            t_ms = int(msg.time_boot_ms)
            span = self._attitude_span_ms
            self._attitude_span_ms = (t_ms, t_ms) if span is None else (span[0], t_ms)
        elif kind == "LOCAL_POSITION_NED":
            last = self.last_position
            if last is not None and msg.time_boot_ms <= last.time_boot_ms:
                self.skipped_samples += 1
                return None
            if not all(math.isfinite(v) for v in (msg.x, msg.y, msg.z)):
                self.bad_samples += 1
                return None
            self.last_position = msg
            self.samples += 1
            obs = convert.observation(msg, self.attitude, self.max_attitude_age_s)
            self.last_observation = obs
            return obs
        elif kind == "EXTENDED_SYS_STATE":
            assert self.vehicle is not None
            self.vehicle.landed_state = msg.landed_state
        elif kind == "STATUSTEXT":
            self.last_statustext = convert.text_of(msg.text)
        return None

    def _heartbeat(self, msg: Any) -> None:
        if self.vehicle is None:
            if not is_autopilot_heartbeat(msg, self.system_id):
                return
            self.vehicle = VehicleState(
                system_id=msg.get_srcSystem(),
                component_id=msg.get_srcComponent(),
                autopilot=msg.autopilot,
                kind=convert.autopilot_kind(msg.autopilot),
            )
        elif not self._from_vehicle(msg):
            return
        v = self.vehicle
        v.vehicle_type = msg.type
        v.base_mode = msg.base_mode
        v.custom_mode = msg.custom_mode
        v.system_status = msg.system_status
        v.heartbeats += 1
        header = getattr(msg, "_header", None)
        v.signed = bool(header is not None and header.incompat_flags & 1)
