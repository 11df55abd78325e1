"""The one place that maps MAVLink fields, units and frames to ours, and back. No I/O.

MAVLink's LOCAL_POSITION_NED is already local NED in metres and ATTITUDE is roll/pitch/yaw in rad
with body FRD rates, which are our frames; what this module does is name and check them, turn
milliseconds into seconds, build the outgoing messages (SET_ATTITUDE_TARGET, COMMAND_LONG,
HEARTBEAT) and decode the autopilots' mode encodings (PX4 and ArduPilot).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from offboard.interfaces import Command, Observation
from offboard.protocol import ids, modes, type_mask
from offboard.protocol.dialect import mavlink
from offboard.protocol.modes import Px4Main, Px4Sub, px4_custom_mode, px4_mode

# --- identities ------------------------------------------------------------------------------

OWN_SYSTEM_ID = 245
"""Our MAVLink system id (an onboard controller program, as MAVSDK's default is 245)."""
OWN_COMPONENT_ID = ids.COMP_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT_ID = ids.COMP_AUTOPILOT1  # 1

PX4 = "px4"
ARDUPILOT = "ardupilot"

# --- names kept for existing callers (the facts live in offboard.protocol) ---------------------

IGNORE_ROLL_RATE = type_mask.IGNORE_ROLL_RATE
IGNORE_PITCH_RATE = type_mask.IGNORE_PITCH_RATE
IGNORE_YAW_RATE = type_mask.IGNORE_YAW_RATE
IGNORE_THRUST = type_mask.IGNORE_THRUST
IGNORE_ATTITUDE = type_mask.IGNORE_ATTITUDE
TYPE_MASK_RATES = type_mask.RATES_THRUST  # 128
TYPE_MASK_ATTITUDE = type_mask.ATTITUDE_THRUST  # 7

PX4_MAIN_MODES = modes.PX4_MAIN_MODES
PX4_AUTO_SUB_MODES = modes.PX4_AUTO_SUB_MODES
PX4_MAIN_OFFBOARD = int(Px4Main.OFFBOARD)
PX4_MAIN_AUTO = int(Px4Main.AUTO)
PX4_SUB_LOITER = int(Px4Sub.LOITER)
PX4_SUB_LAND = int(Px4Sub.LAND)

ARDUPILOT_MODES = modes.COPTER_MODES
ARDUPILOT_GUIDED_NOGPS = int(modes.CopterMode.GUIDED_NOGPS)
ARDUPILOT_LOITER = int(modes.CopterMode.LOITER)
ARDUPILOT_LAND = int(modes.CopterMode.LAND)
ARDUPILOT_GUID_OPTIONS_REAL_THRUST = modes.GUID_OPTIONS_REAL_THRUST

MAV_RESULT_NAMES = ids.MAV_RESULT_NAMES


def autopilot_kind(autopilot: int) -> str | None:
    """PX4 or ArduPilot from HEARTBEAT.autopilot, None for anything else."""
    if autopilot == ids.AUTOPILOT_PX4:
        return PX4
    if autopilot == ids.AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    return None


def mode_name(kind: str | None, custom_mode: int) -> str:
    """A readable flight mode name, e.g. 'OFFBOARD', 'AUTO.LOITER', 'GUIDED_NOGPS'."""
    if kind == PX4:
        return modes.px4_mode_name(*px4_mode(custom_mode))
    if kind == ARDUPILOT:
        return modes.copter_mode_name(custom_mode)
    return f"custom mode {custom_mode}"


def is_offboard_mode(kind: str | None, custom_mode: int) -> bool:
    """The mode in which the vehicle flies our SET_ATTITUDE_TARGET: OFFBOARD or GUIDED_NOGPS."""
    if kind == PX4:
        return px4_mode(custom_mode)[0] == PX4_MAIN_OFFBOARD
    if kind == ARDUPILOT:
        return custom_mode == ARDUPILOT_GUIDED_NOGPS
    return False


def is_armed(base_mode: int) -> bool:
    return bool(base_mode & ids.FLAG_SAFETY_ARMED)


def offboard_mode_params(kind: str) -> tuple[float, float, float]:
    """DO_SET_MODE param1..3 for the offboard mode of this autopilot."""
    if kind == ARDUPILOT:
        return 1.0, float(ARDUPILOT_GUIDED_NOGPS), 0.0
    return 1.0, float(PX4_MAIN_OFFBOARD), 0.0


def hold_mode_params(kind: str, land: bool) -> tuple[float, float, float]:
    """DO_SET_MODE param1..3 for hold (PX4 AUTO.LOITER / ArduPilot LOITER) or land."""
    if kind == ARDUPILOT:
        return 1.0, float(ARDUPILOT_LAND if land else ARDUPILOT_LOITER), 0.0
    return 1.0, float(PX4_MAIN_AUTO), float(PX4_SUB_LAND if land else PX4_SUB_LOITER)


def mode_from_params(kind: str, params: tuple[float, float, float]) -> int:
    """The HEARTBEAT custom_mode that DO_SET_MODE with these params should produce."""
    if kind == ARDUPILOT:
        return int(params[1])
    return px4_custom_mode(int(params[1]), int(params[2]))


def offboard_label(kind: str | None) -> str:
    return "GUIDED_NOGPS" if kind == ARDUPILOT else "OFFBOARD"


# --- telemetry -> observation ----------------------------------------------------------------


def _vec(*values: Any) -> np.ndarray:
    return np.array([float(v) for v in values], dtype=float)


def observation(lpn: Any, attitude: Any | None, max_attitude_age_s: float = 0.2) -> Observation:
    """An Observation from LOCAL_POSITION_NED and the latest ATTITUDE (or None).

    Time is lpn.time_boot_ms / 1000 (vehicle time, s). The attitude is used when its own
    time_boot_ms is within max_attitude_age_s of the position sample (either side), else the
    observation has no attitude. Non-finite attitude fields are dropped, not passed on.
    """
    t_s = lpn.time_boot_ms / 1000.0
    pos = _vec(lpn.x, lpn.y, lpn.z)
    vel = (float(lpn.vx), float(lpn.vy), float(lpn.vz))
    euler = rates = None
    if attitude is not None and abs(attitude.time_boot_ms / 1000.0 - t_s) <= max_attitude_age_s:
        # finiteness on the floats first: three np.isfinite calls cost more than the sample
        e = (float(attitude.roll), float(attitude.pitch), float(attitude.yaw))
        r = (float(attitude.rollspeed), float(attitude.pitchspeed), float(attitude.yawspeed))
        euler = np.array(e) if _finite(e) else None
        rates = np.array(r) if _finite(r) else None
    return Observation(
        t_s=t_s,
        pos_ned_m=pos,
        euler_rad=euler,
        rates_frd_rad_s=rates,
        vel_ned_m_s=np.array(vel) if _finite(vel) else None,
    )


def _finite(values: Sequence[float]) -> bool:
    return all(math.isfinite(v) for v in values)


# --- command -> SET_ATTITUDE_TARGET ------------------------------------------------------------


def clamp_command(cmd: Command, max_rate_rad_s: tuple[float, float, float]) -> Command:
    """Thrust into 0..1 and each body rate into +-max_rate_rad_s (finite input assumed)."""
    lim = np.asarray(max_rate_rad_s, dtype=float)
    rates = np.clip(np.asarray(cmd.rates_frd_rad_s, dtype=float), -lim, lim)
    return Command(cmd.t_s, float(min(max(cmd.thrust, 0.0), 1.0)), rates)


def finalize_command(
    cmd: Command, hover: Command, max_rate_rad_s: tuple[float, float, float], t_s: float
) -> tuple[Command, bool]:
    """What may be sent for ``cmd`` answering the sample at ``t_s``: non-finite -> ``hover``.

    The result is clamped and carries t_s (the sample's vehicle time, which becomes the
    time_boot_ms that pairs it with its sample). Returns (command, whether it was non-finite).
    fly and replay both use this, so that a replayed command equals the one that went out.
    On Python floats: the same values ``clamp_command`` gives (np.clip's rule: a bound that
    ties wins), without its numpy calls.
    """
    rates = np.asarray(cmd.rates_frd_rad_s, dtype=float)
    values = rates.tolist() if rates.shape == (3,) else None
    thrust = cmd.thrust
    bad = values is None or not (math.isfinite(thrust) and _finite(values))
    if bad or values is None:
        thrust, values = hover.thrust, np.asarray(hover.rates_frd_rad_s, dtype=float).tolist()
    clamped = []
    for v, lim in zip(values, max_rate_rad_s, strict=True):
        lo, hi = -float(lim), float(lim)
        v = v if v > lo else lo  # np.maximum / np.minimum as np.clip applies them
        clamped.append(v if v < hi else hi)
    return Command(t_s, float(min(max(float(thrust), 0.0), 1.0)), np.array(clamped)), bad


def time_boot_ms(t_s: float) -> int:
    """Vehicle time s -> MAVLink's uint32 time_boot_ms (rounded, wrapped)."""
    if not math.isfinite(t_s) or t_s < 0:
        return 0
    return round(t_s * 1000.0) & 0xFFFFFFFF


def set_attitude_target(cmd: Command, target_system: int, target_component: int) -> Any:
    """SET_ATTITUDE_TARGET, type_mask 128: thrust and body FRD rates, q identity.

    time_boot_ms is the time of the observation the command answers (cmd.t_s), which is how a
    replay pairs a recorded command with its telemetry sample.
    """
    p, q, r = (float(x) for x in cmd.rates_frd_rad_s)
    return mavlink.MAVLink_set_attitude_target_message(
        time_boot_ms(cmd.t_s),
        target_system,
        target_component,
        TYPE_MASK_RATES,
        [1.0, 0.0, 0.0, 0.0],
        p,
        q,
        r,
        float(cmd.thrust),
    )


def level_attitude_target(
    t_s: float, yaw_rad: float, thrust: float, target_system: int, target_component: int
) -> Any:
    """SET_ATTITUDE_TARGET with a level attitude (roll = pitch = 0, given yaw) and thrust.

    type_mask 7 (rates ignored): the vehicle's attitude loop levels it; the stale-telemetry
    failsafe sends this.
    """
    yaw = yaw_rad if math.isfinite(yaw_rad) else 0.0
    q = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
    return mavlink.MAVLink_set_attitude_target_message(
        time_boot_ms(t_s),
        target_system,
        target_component,
        TYPE_MASK_ATTITUDE,
        q,
        0.0,
        0.0,
        0.0,
        float(min(max(thrust, 0.0), 1.0)),
    )


def command_from_attitude_target(msg: Any) -> Command | None:
    """The Command a recorded SET_ATTITUDE_TARGET with type_mask 128 carries (else None)."""
    if msg.type_mask != TYPE_MASK_RATES:
        return None
    return Command(
        msg.time_boot_ms / 1000.0,
        float(msg.thrust),
        _vec(msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
    )


def as_sent(cmd: Command) -> Command:
    """The command as it reads back from the wire (fields rounded to float32)."""
    return Command(
        time_boot_ms(cmd.t_s) / 1000.0,
        float(np.float32(cmd.thrust)),
        np.asarray(cmd.rates_frd_rad_s, dtype=np.float32).astype(float),
    )


# --- other outgoing messages -------------------------------------------------------------------


def heartbeat() -> Any:
    """Our HEARTBEAT: an onboard controller, no autopilot of its own, active."""
    return mavlink.MAVLink_heartbeat_message(
        ids.TYPE_ONBOARD_CONTROLLER,
        ids.AUTOPILOT_INVALID,
        0,
        0,
        ids.STATE_ACTIVE,
        3,
    )


@dataclass(frozen=True)
class CommandLong:
    """A COMMAND_LONG to send, before the target and the confirmation counter are filled in."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    label: str  # what it asks for, in words, e.g. "switch to OFFBOARD"

    def message(self, target_system: int, target_component: int, confirmation: int) -> Any:
        return mavlink.MAVLink_command_long_message(
            target_system, target_component, self.command, confirmation & 0xFF, *self.params
        )


def set_message_interval(msg_id: int, rate_hz: float, name: str) -> CommandLong:
    interval_us = 1e6 / rate_hz
    return CommandLong(
        ids.CMD_SET_MESSAGE_INTERVAL,
        (float(msg_id), interval_us, 0, 0, 0, 0, 0),
        f"stream {name} at {rate_hz:g} Hz",
    )


def set_mode(params: tuple[float, float, float], label: str) -> CommandLong:
    return CommandLong(ids.CMD_DO_SET_MODE, (*params, 0.0, 0.0, 0.0, 0.0), label)


def arm_disarm(arm: bool) -> CommandLong:
    return CommandLong(
        ids.CMD_COMPONENT_ARM_DISARM,
        (1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0),
        "arm" if arm else "disarm",
    )


def statustext(text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> Any:
    """STATUSTEXT with text cut to MAVLink's 50 bytes."""
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50], 0, 0)


def param_request_read(target_system: int, target_component: int, name: str) -> Any:
    return mavlink.MAVLink_param_request_read_message(
        target_system, target_component, name.encode("ascii"), -1
    )


def text_of(value: Any) -> str:
    """A MAVLink char[] field as str (pymavlink gives bytes or str depending on version)."""
    if isinstance(value, bytes):
        value = value.decode("ascii", "replace")
    return str(value).rstrip("\x00")
