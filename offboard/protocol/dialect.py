"""The one pymavlink dialect both packages use: MAVLink 2, ardupilotmega (which includes common).

Other modules take ``mavlink`` from here. ``COMMON_MESSAGE_IDS`` is the message set of the
common dialect alone, which is what a PX4 vehicle (the stub) knows.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20 import common as _common

COMMON_MESSAGE_IDS: frozenset[int] = frozenset(_common.mavlink_map)

__all__ = ["COMMON_MESSAGE_IDS", "mavlink"]
