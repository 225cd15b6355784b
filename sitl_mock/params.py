"""Parameter store and the two wire encodings of integer parameters.

PARAM_VALUE carries every value in a float field. PX4 copies an integer's bytes into that
float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, which MAVSDK decodes bytewise for
PX4); ArduPilot converts the integer to a float (PARAM_ENCODE_C_CAST). Getting this wrong
makes MAVSDK read nonsense, so the encoding is explicit here.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

# struct format and integer range of each MAV_PARAM_TYPE we use.
_INT_FORMATS: dict[int, tuple[str, int, int]] = {
    mavlink.MAV_PARAM_TYPE_UINT8: ("<B", 0, 0xFF),
    mavlink.MAV_PARAM_TYPE_INT8: ("<b", -0x80, 0x7F),
    mavlink.MAV_PARAM_TYPE_UINT16: ("<H", 0, 0xFFFF),
    mavlink.MAV_PARAM_TYPE_INT16: ("<h", -0x8000, 0x7FFF),
    mavlink.MAV_PARAM_TYPE_UINT32: ("<I", 0, 0xFFFFFFFF),
    mavlink.MAV_PARAM_TYPE_INT32: ("<i", -0x80000000, 0x7FFFFFFF),
}
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
INT16 = mavlink.MAV_PARAM_TYPE_INT16
INT8 = mavlink.MAV_PARAM_TYPE_INT8


class ParamEncoding(Enum):
    """How integers travel in PARAM_VALUE.param_value."""

    BYTEWISE = "bytewise"  # PX4
    C_CAST = "c_cast"  # ArduPilot


@dataclass(frozen=True, slots=True)
class ParamDef:
    """One parameter: name (<= 16 chars), MAV_PARAM_TYPE and default value."""

    name: str
    ptype: int
    default: float


def encode_value(value: float, ptype: int, encoding: ParamEncoding) -> float:
    """Value as it goes into the float field of PARAM_VALUE / PARAM_SET."""
    if ptype not in _INT_FORMATS or encoding is ParamEncoding.C_CAST:
        return float(value)
    fmt = _INT_FORMATS[ptype][0]
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return struct.unpack("<f", raw)[0]


def decode_value(wire: float, ptype: int, encoding: ParamEncoding) -> float | None:
    """Inverse of :func:`encode_value`; None when the wire value is not a valid ``ptype``."""
    if ptype not in _INT_FORMATS:
        return float(wire) if math.isfinite(wire) else None
    fmt, lo, hi = _INT_FORMATS[ptype]
    if encoding is ParamEncoding.BYTEWISE:
        raw = struct.pack("<f", wire)
        return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])
    if not math.isfinite(wire):
        return None
    as_int = round(wire)
    return float(as_int) if lo <= as_int <= hi else None


class ParamStore:
    """Ordered parameters of one vehicle with index lookup for the parameter protocol."""

    def __init__(self, defs: Iterable[ParamDef], encoding: ParamEncoding) -> None:
        self._defs = tuple(defs)
        self._index = {d.name: i for i, d in enumerate(self._defs)}
        self._values = [float(d.default) for d in self._defs]
        self.encoding = encoding
        self.version = 0  # bumped on every change so users can cache derived values

    def __len__(self) -> int:
        return len(self._defs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def get(self, name: str) -> float:
        """Current value (raises KeyError for a name the personality does not define)."""
        return self._values[self._index[name]]

    def set(self, name: str, value: float) -> None:
        """Set a value locally (tests, scenarios); no range check beyond the type."""
        self._values[self._index[name]] = float(value)
        self.version += 1

    def find(self, name: str, index: int) -> int | None:
        """Index of a parameter named ``name``, or by ``index`` when it is >= 0 and no name."""
        if index >= 0 and not name:
            return index if index < len(self._defs) else None
        return self._index.get(name)

    def value_message(self, index: int) -> mavlink.MAVLink_param_value_message:
        """PARAM_VALUE for parameter ``index`` with the right count and encoding."""
        d = self._defs[index]
        wire = encode_value(self._values[index], d.ptype, self.encoding)
        return mavlink.MAVLink_param_value_message(
            d.name.encode("ascii"), wire, d.ptype, len(self._defs), index)

    def set_from_wire(self, name: str, wire: float, wire_type: int) -> int | None:
        """Apply a PARAM_SET; returns the index to echo, None for an unknown name.

        A value of the wrong type or out of range leaves the parameter unchanged (the echo
        then carries the old value, as both autopilots answer a rejected set).
        """
        idx = self._index.get(name)
        if idx is None:
            return None
        ptype = self._defs[idx].ptype
        if self.encoding is ParamEncoding.BYTEWISE and wire_type != ptype:
            return idx
        value = decode_value(wire, ptype, self.encoding)
        if value is not None:
            self._values[idx] = value
            self.version += 1
        return idx
