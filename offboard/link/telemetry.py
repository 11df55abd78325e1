"""Observation assembly: a pure function of the received message sequence. No I/O, no clock.

``offboard fly`` feeds every received message here, in order; ``offboard replay`` feeds the
messages of a tlog in the same order and gets the same observations and the same
``control_active`` flags, which is what lets a replay reproduce a flight command for command.

Rules (documented in docs/flying.md):
- the autopilot is the first HEARTBEAT from component 1 with a non-zero system id and an
  autopilot other than MAV_AUTOPILOT_INVALID (or the given system id); other systems are ignored;
- each LOCAL_POSITION_NED from it with a time_boot_ms newer than the last one (by at most
  ``CLOCK_JUMP_MS``) and a finite position is a new sample, paired with the latest ATTITUDE
  (when within 0.2 s of it); duplicates, older ones (by at most ``CLOCK_BACK_MS``: reordered)
  and non-finite ones are skipped;
- a stamp further ahead than CLOCK_JUMP_MS or further back than CLOCK_BACK_MS (a spoofed
  stamp, a jump of the vehicle's clock, a reboot: time_boot_ms back near 0) is not a sample:
  it is counted (``jump_samples``) and kept as the candidate of a new timeline. The next stamp
  continuing the old timeline drops the candidate (a lone spoofed stamp changes nothing); the
  next one continuing the candidate's (newer by 0 < dt <= CLOCK_JUMP_MS) confirms the jump:
  the assembler re-synchronises on it (``clock_jumps``, ``last_jump``) and takes samples from
  the new timeline on. ``vehicle_time_s`` is the vehicle time with every confirmed jump
  removed: continuous and increasing, what flight time is measured on;
- ``control_active`` is true while the latest autopilot HEARTBEAT reports the offboard mode
  (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS) and armed: the controller runs on the samples that
  arrive while it is true, hover is sent otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from offboard.interfaces import Observation
from offboard.link import convert
from offboard.protocol import ids

CLOCK_JUMP_MS = 5_000  # a sample further ahead of the last: a jump of the vehicle's clock
CLOCK_BACK_MS = 1_000  # further behind (older ones are reordered packets): a jump back
REBOOT_MS = 10_000  # a jump back to a stamp below this: the vehicle rebooted


class JumpKind(StrEnum):
    FORWARD = "forward"
    BACK = "back"
    REBOOT = "reboot"


@dataclass(frozen=True)
class ClockJump:
    """A confirmed jump of the vehicle's clock: time_boot_ms went from ``from_ms`` (the last
    sample of the old timeline) to ``to_ms`` (the first of the new one)."""

    kind: JumpKind
    from_ms: int
    to_ms: int

    @property
    def jump_s(self) -> float:
        return (self.to_ms - self.from_ms) / 1000.0


def jump_kind(from_ms: int, to_ms: int) -> JumpKind:
    if to_ms > from_ms:
        return JumpKind.FORWARD
    return JumpKind.REBOOT if to_ms < REBOOT_MS else JumpKind.BACK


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
        self.jump_samples = 0  # stamps beyond the jump bounds: not samples
        self.clock_jumps = 0  # confirmed jumps: re-synchronised on the new timeline
        self.last_jump: ClockJump | None = None
        self._candidate_ms: int | None = None  # a stamp beyond the bounds, awaiting a second
        self._offset_ms = 0  # vehicle_time = time_boot_ms + offset (jumps removed)

    @property
    def vehicle_time_s(self) -> float | None:
        """The last sample's vehicle time with every confirmed jump removed, s (None: none)."""
        last = self.last_position
        return None if last is None else (int(last.time_boot_ms) + self._offset_ms) / 1000.0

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
            if span is None or not 0 <= t_ms - span[1] <= CLOCK_JUMP_MS:
                # the first, or its clock jumped: the rate is measured from here on
                self._attitude_span_ms, self.attitudes = (t_ms, t_ms), 1
            else:
                self._attitude_span_ms = (span[0], t_ms)
        elif kind == "LOCAL_POSITION_NED":
            if not all(math.isfinite(v) for v in (msg.x, msg.y, msg.z)):
                self.bad_samples += 1
                return None
            if not self._new_stamp(int(msg.time_boot_ms)):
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

    def _new_stamp(self, t_ms: int) -> bool:
        """Whether a (finite) LOCAL_POSITION_NED stamped t_ms is a new sample; counts and
        re-synchronises as the module docstring says."""
        last = self.last_position
        if last is None:
            return True
        last_ms = int(last.time_boot_ms)
        dt = t_ms - last_ms
        if 0 < dt <= CLOCK_JUMP_MS:
            self._candidate_ms = None  # the old timeline goes on: a lone outlier was nothing
            return True
        if -CLOCK_BACK_MS <= dt <= 0:
            self.skipped_samples += 1  # a duplicate or a reordered packet
            return False
        cand = self._candidate_ms
        if cand is not None and 0 < t_ms - cand <= CLOCK_JUMP_MS:
            self._candidate_ms = None
            self.clock_jumps += 1
            self.last_jump = ClockJump(jump_kind(last_ms, cand), last_ms, cand)
            # The candidate lands one of the new timeline's steps after the last sample.
            self._offset_ms = last_ms + self._offset_ms + (t_ms - cand) - cand
            return True
        self.jump_samples += 1
        self._candidate_ms = t_ms
        return False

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
