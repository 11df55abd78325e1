"""The stub's parameter protocol: a personality's tunables under the names that autopilot uses.

A ``ParamSpec`` ties one MAVLink parameter name (e.g. PX4's ``COM_OF_LOSS_T``, ArduPilot's
``GUID_TIMEOUT``) to an attribute of the personality's settings dataclass, with its wire type,
its range in the parameter's own unit and the factor from that unit to the attribute's SI unit
(ArduPilot's ``LAND_SPEED`` is cm/s, the attribute m/s: scale 0.01). ``Parameters`` answers
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET with PARAM_VALUE messages; a set changes
the attribute, so the behaviour that reads it changes at once. Values travel as float32 (the
"C cast" encoding, MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT) with the spec's MAV_PARAM_TYPE.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from offboard.protocol.dialect import mavlink as mavlink2

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32  # 9
INT32 = mavlink2.MAV_PARAM_TYPE_INT32  # 6
NAME_LEN = 16


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: ``name`` on the wire, ``attr`` of the settings object, ``lo``..``hi`` in
    the parameter's unit, ``scale`` = attribute value / parameter value."""

    name: str
    attr: str
    ptype: int = REAL32
    lo: float = -math.inf
    hi: float = math.inf
    scale: float = 1.0  # INT32 parameters: 1
    readonly: bool = False  # a PARAM_SET is refused (PARAM_VALUE with the value in force)


def _f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


class Parameters:
    """The parameter table of one personality over its settings object ``target``."""

    def __init__(self, specs: tuple[ParamSpec, ...], target: Any) -> None:
        self.specs = specs
        self.target = target
        self._index = {s.name: i for i, s in enumerate(specs)}
        self.sets = 0  # PARAM_SETs applied

    @property
    def count(self) -> int:
        return len(self.specs)

    def value(self, name: str) -> float:
        """The parameter's value in its own unit (KeyError if unknown)."""
        s = self.specs[self._index[name]]
        v = getattr(self.target, s.attr) / s.scale
        return float(round(v)) if s.ptype == INT32 else float(v)

    def as_dict(self) -> dict[str, float]:
        """{name: value} in table order (the JSON record's ``params``)."""
        return {s.name: self.value(s.name) for s in self.specs}

    def message(self, index: int) -> mavlink2.MAVLink_message:
        s = self.specs[index]
        return mavlink2.MAVLink_param_value_message(
            s.name.encode(), _f32(self.value(s.name)), s.ptype, self.count, index
        )

    def all_messages(self) -> list[mavlink2.MAVLink_message]:
        return [self.message(i) for i in range(self.count)]

    def read(self, name: str, index: int) -> mavlink2.MAVLink_message | None:
        """PARAM_REQUEST_READ: by index when index >= 0, else by name; None if unknown."""
        if index >= 0:
            return self.message(index) if index < self.count else None
        i = self._index.get(name)
        return None if i is None else self.message(i)

    def set(self, name: str, value: float) -> tuple[mavlink2.MAVLink_message | None, str | None]:
        """PARAM_SET -> (PARAM_VALUE with the value now in force, or None if the name is
        unknown; None if applied or the rejection reason). A value that is not finite, out of
        range or not an integer for an INT32 parameter leaves the old value."""
        i = self._index.get(name)
        if i is None:
            return None, "unknown_param"
        s = self.specs[i]
        if s.readonly:
            return self.message(i), "read_only_param"
        ok = math.isfinite(value) and s.lo <= value <= s.hi
        if ok and s.ptype == INT32:
            ok = value == round(value)
        if not ok:
            return self.message(i), "bad_param_value"
        v = float(round(value)) if s.ptype == INT32 else float(value)
        setattr(self.target, s.attr, int(v) if s.ptype == INT32 else v * s.scale)
        self.sets += 1
        return self.message(i), None


def param_name(raw: Any) -> str:
    """PARAM_* param_id (bytes or str, NUL-padded to 16) -> the name."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
