"""SET_ATTITUDE_TARGET / ATTITUDE_TARGET type_mask bits and the two masks the controller sends.

A set bit means "ignore this field". From pymavlink's ATTITUDE_TARGET_TYPEMASK enum.
"""

from __future__ import annotations

from offboard.protocol.dialect import mavlink

IGNORE_ROLL_RATE: int = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE  # 1
IGNORE_PITCH_RATE: int = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE  # 2
IGNORE_YAW_RATE: int = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE  # 4
IGNORE_THRUST: int = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE  # 64
IGNORE_ATTITUDE: int = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128
IGNORE_RATES: tuple[int, int, int] = (IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE)
"""The rate bits in body axis order (roll, pitch, yaw)."""

RATES_THRUST = IGNORE_ATTITUDE
"""128: thrust and body rates, q ignored (identity sent)."""
ATTITUDE_THRUST = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE
"""7: q and thrust, rates ignored."""
