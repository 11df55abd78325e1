"""MAVLink ids as named constants, taken from pymavlink's generated enums.

Message ids (MSG_*), command ids (CMD_*), MAV_RESULT codes and names, MAV_AUTOPILOT values, the
MAV_TYPEs that are not autopilots, MAV_MODE_FLAG bits, MAV_STATE and MAV_LANDED_STATE values,
component ids, and the rule that tells an autopilot's HEARTBEAT.
"""

from __future__ import annotations

from offboard.protocol.dialect import mavlink

# --- message ids -----------------------------------------------------------------------------
MSG_HEARTBEAT: int = mavlink.MAVLINK_MSG_ID_HEARTBEAT  # 0
MSG_SYS_STATUS: int = mavlink.MAVLINK_MSG_ID_SYS_STATUS  # 1
MSG_SYSTEM_TIME: int = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME  # 2
MSG_PARAM_REQUEST_READ: int = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ  # 20
MSG_PARAM_VALUE: int = mavlink.MAVLINK_MSG_ID_PARAM_VALUE  # 22
MSG_ATTITUDE: int = mavlink.MAVLINK_MSG_ID_ATTITUDE  # 30
MSG_ATTITUDE_QUATERNION: int = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION  # 31
MSG_LOCAL_POSITION_NED: int = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # 32
MSG_COMMAND_INT: int = mavlink.MAVLINK_MSG_ID_COMMAND_INT  # 75
MSG_COMMAND_LONG: int = mavlink.MAVLINK_MSG_ID_COMMAND_LONG  # 76
MSG_COMMAND_ACK: int = mavlink.MAVLINK_MSG_ID_COMMAND_ACK  # 77
MSG_SET_ATTITUDE_TARGET: int = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET  # 82
MSG_ATTITUDE_TARGET: int = mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET  # 83
MSG_TIMESYNC: int = mavlink.MAVLINK_MSG_ID_TIMESYNC  # 111
MSG_AUTOPILOT_VERSION: int = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION  # 148
MSG_STATUSTEXT: int = mavlink.MAVLINK_MSG_ID_STATUSTEXT  # 253
MSG_HOME_POSITION: int = mavlink.MAVLINK_MSG_ID_HOME_POSITION  # 242
MSG_MESSAGE_INTERVAL: int = mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL  # 244
MSG_EXTENDED_SYS_STATE: int = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE  # 245

# --- command ids (MAV_CMD) ----------------------------------------------------------------------
CMD_NAV_LOITER_UNLIM: int = mavlink.MAV_CMD_NAV_LOITER_UNLIM  # 17
CMD_NAV_LAND: int = mavlink.MAV_CMD_NAV_LAND  # 21
CMD_DO_SET_MODE: int = mavlink.MAV_CMD_DO_SET_MODE  # 176
CMD_COMPONENT_ARM_DISARM: int = mavlink.MAV_CMD_COMPONENT_ARM_DISARM  # 400
CMD_GET_HOME_POSITION: int = mavlink.MAV_CMD_GET_HOME_POSITION  # 410
CMD_GET_MESSAGE_INTERVAL: int = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL  # 510
CMD_SET_MESSAGE_INTERVAL: int = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL  # 511
CMD_REQUEST_MESSAGE: int = mavlink.MAV_CMD_REQUEST_MESSAGE  # 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES: int = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES  # 520
ARM_FORCE_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that forces arming/disarming (not a pymavlink enum)."""

# --- MAV_RESULT ----------------------------------------------------------------------------------
RESULT_ACCEPTED: int = mavlink.MAV_RESULT_ACCEPTED  # 0
RESULT_TEMPORARILY_REJECTED: int = mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # 1
RESULT_DENIED: int = mavlink.MAV_RESULT_DENIED  # 2
RESULT_UNSUPPORTED: int = mavlink.MAV_RESULT_UNSUPPORTED  # 3
RESULT_FAILED: int = mavlink.MAV_RESULT_FAILED  # 4
RESULT_IN_PROGRESS: int = mavlink.MAV_RESULT_IN_PROGRESS  # 5
RESULT_CANCELLED = 6  # in MAVLink's common.xml, not in every pymavlink release
MAV_RESULT_NAMES: dict[int, str] = {
    RESULT_ACCEPTED: "ACCEPTED",
    RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED",
    RESULT_DENIED: "DENIED",
    RESULT_UNSUPPORTED: "UNSUPPORTED",
    RESULT_FAILED: "FAILED",
    RESULT_IN_PROGRESS: "IN_PROGRESS",
    RESULT_CANCELLED: "CANCELLED",
}

# --- MAV_AUTOPILOT and MAV_TYPE ------------------------------------------------------------------
AUTOPILOT_ARDUPILOTMEGA: int = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
AUTOPILOT_INVALID: int = mavlink.MAV_AUTOPILOT_INVALID  # 8
AUTOPILOT_PX4: int = mavlink.MAV_AUTOPILOT_PX4  # 12
TYPE_QUADROTOR: int = mavlink.MAV_TYPE_QUADROTOR  # 2
TYPE_ONBOARD_CONTROLLER: int = mavlink.MAV_TYPE_ONBOARD_CONTROLLER  # 18
NOT_AUTOPILOT_TYPES: frozenset[int] = frozenset(
    {
        mavlink.MAV_TYPE_GCS,  # 6
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,  # 18
        mavlink.MAV_TYPE_GIMBAL,  # 26
        mavlink.MAV_TYPE_ADSB,  # 27
    }
)
"""HEARTBEAT types that never belong to an autopilot, whatever their autopilot field says."""

# --- components ----------------------------------------------------------------------------------
COMP_AUTOPILOT1: int = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
COMP_ONBOARD_COMPUTER: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191

# --- MAV_MODE_FLAG (HEARTBEAT.base_mode bits) --------------------------------------------------
FLAG_CUSTOM_MODE: int = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
FLAG_AUTO: int = mavlink.MAV_MODE_FLAG_AUTO_ENABLED  # 4
FLAG_GUIDED: int = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED  # 8
FLAG_STABILIZE: int = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED  # 16
FLAG_MANUAL_INPUT: int = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED  # 64
FLAG_SAFETY_ARMED: int = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128

# --- MAV_STATE and MAV_LANDED_STATE ---------------------------------------------------------------
STATE_STANDBY: int = mavlink.MAV_STATE_STANDBY  # 3
STATE_ACTIVE: int = mavlink.MAV_STATE_ACTIVE  # 4
STATE_CRITICAL: int = mavlink.MAV_STATE_CRITICAL  # 5
LANDED_STATE_ON_GROUND: int = mavlink.MAV_LANDED_STATE_ON_GROUND  # 1
LANDED_STATE_IN_AIR: int = mavlink.MAV_LANDED_STATE_IN_AIR  # 2
LANDED_STATE_LANDING: int = mavlink.MAV_LANDED_STATE_LANDING  # 4


def is_autopilot(system_id: int, component_id: int, autopilot: int, vehicle_type: int) -> bool:
    """Does a HEARTBEAT with these fields come from an autopilot?

    Component 1 (AUTOPILOT1), a non-zero system id, an autopilot other than
    MAV_AUTOPILOT_INVALID and a type outside NOT_AUTOPILOT_TYPES.
    """
    return (
        system_id != 0
        and component_id == COMP_AUTOPILOT1
        and autopilot != AUTOPILOT_INVALID
        and vehicle_type not in NOT_AUTOPILOT_TYPES
    )
