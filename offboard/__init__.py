"""PF-MPC offboard control of quadcopters over MAVLink.

The numerical core (``offboard.model``, ``offboard.estimation``, ``offboard.control``,
``offboard.controller``) is pure numpy: no sockets, no pymavlink, no wall clock.
"""

__version__ = "0.2.0"
