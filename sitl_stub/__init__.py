"""sitl_stub: a PX4-like stub vehicle flying the paper's dynamics, speaking MAVLink 2 over UDP.

Layers (each imports only those below it): physics, flight (inner loops), sensors, autopilot
(commander logic), mavlink (codec), vehicle (all of it on a simulated clock), records, server
(sockets and pacing), __main__ (the ``sitl-stub`` command).
"""
