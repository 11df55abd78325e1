"""The MAVLink side of the controller: conversion, protocol session, connection, tlog files.

``convert``, ``telemetry`` and ``session`` do no I/O (time is an argument); ``connection`` owns
the pymavlink link and ``tlog`` the log files. The MAVLink facts they share with ``sitl_stub``
are in ``offboard.protocol``; MAVLink 2 is chosen on each connection, not in the environment.
"""
