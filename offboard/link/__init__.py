"""The MAVLink side of the controller: conversion, protocol session, connection, tlog files.

``convert``, ``telemetry`` and ``session`` do no I/O (time is an argument); ``connection`` owns
the pymavlink link and ``tlog`` the log files. MAVLink 2 is selected before pymavlink loads.
"""

import os

os.environ["MAVLINK20"] = "1"
