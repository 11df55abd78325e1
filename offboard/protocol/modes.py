"""Flight modes of PX4 and ArduCopter, with names, and PX4's custom_mode encoding.

PX4 puts its main mode in bits 16-23 of HEARTBEAT.custom_mode and its AUTO sub mode in bits
24-31 (e.g. OFFBOARD = 6 << 16 = 393216, AUTO.LOITER = 4 << 16 | 3 << 24 = 50593792);
ArduCopter's custom_mode is its mode number.
"""

from __future__ import annotations

from enum import IntEnum

from offboard.protocol.dialect import mavlink


class Px4Main(IntEnum):
    """PX4 main modes (custom_mode bits 16-23)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8
    SIMPLE = 9
    TERMINATION = 10


class Px4Sub(IntEnum):
    """PX4 AUTO sub modes (custom_mode bits 24-31); NONE outside AUTO."""

    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class CopterMode(IntEnum):
    """ArduCopter flight modes (HEARTBEAT.custom_mode), from pymavlink's COPTER_MODE enum."""

    STABILIZE = mavlink.COPTER_MODE_STABILIZE
    ACRO = mavlink.COPTER_MODE_ACRO
    ALT_HOLD = mavlink.COPTER_MODE_ALT_HOLD
    AUTO = mavlink.COPTER_MODE_AUTO
    GUIDED = mavlink.COPTER_MODE_GUIDED
    LOITER = mavlink.COPTER_MODE_LOITER
    RTL = mavlink.COPTER_MODE_RTL
    CIRCLE = mavlink.COPTER_MODE_CIRCLE
    LAND = mavlink.COPTER_MODE_LAND
    DRIFT = mavlink.COPTER_MODE_DRIFT
    SPORT = mavlink.COPTER_MODE_SPORT
    AUTOTUNE = mavlink.COPTER_MODE_AUTOTUNE
    POSHOLD = mavlink.COPTER_MODE_POSHOLD
    BRAKE = mavlink.COPTER_MODE_BRAKE
    THROW = mavlink.COPTER_MODE_THROW
    GUIDED_NOGPS = mavlink.COPTER_MODE_GUIDED_NOGPS
    SMART_RTL = mavlink.COPTER_MODE_SMART_RTL


PX4_MAIN_MODES: dict[int, str] = {int(m): m.name for m in Px4Main}
PX4_AUTO_SUB_MODES: dict[int, str] = {int(s): s.name for s in Px4Sub if s != Px4Sub.NONE}
COPTER_MODES: dict[int, str] = {int(m): m.name for m in CopterMode}

GUID_OPTIONS_REAL_THRUST = 1 << 3
"""ArduCopter parameter GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is thrust, not climb rate."""


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def px4_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from PX4's custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def px4_mode_name(main: int, sub: int) -> str:
    """PX4's name for a mode, e.g. 'OFFBOARD', 'AUTO.LOITER'; unknown ones 'MODE<n>', 'AUTO.<n>'."""
    name = PX4_MAIN_MODES.get(main, f"MODE{main}")
    if main == Px4Main.AUTO:
        name += "." + PX4_AUTO_SUB_MODES.get(sub, str(sub))
    return name


def copter_mode_name(mode: int) -> str:
    """ArduCopter's name for a mode number, e.g. 'GUIDED_NOGPS'; unknown ones 'MODE<n>'."""
    return COPTER_MODES.get(mode, f"MODE{mode}")
