"""MAVLink vocabulary shared by ``offboard`` and ``sitl_stub``: facts only, no behaviour.

One module per fact: ``dialect`` (the pymavlink dialect), ``ids`` (message, command, result,
autopilot, type, mode-flag, state ids), ``modes`` (PX4 and ArduCopter modes), ``type_mask``
(SET_ATTITUDE_TARGET bits), ``framing`` (packet lengths, headers, CRC, signatures) and ``tlog``
(the tlog file format: writer, reader, which system is the autopilot). Nothing here sets
environment variables: the MAVLink 2 dialect module is imported directly.
"""
