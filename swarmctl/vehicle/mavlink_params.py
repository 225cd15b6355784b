"""MAVLink parameter protocol for the pymavlink adapter, socket-free (the failsafe check
of ``swarmctl.vehicle.failsafe`` runs over it).

``ParamClient`` reads (PARAM_REQUEST_READ) and writes (PARAM_SET) one parameter at a time,
re-sending every ``RETRY_S`` until the PARAM_VALUE echo or the deadline. Integers travel
as each autopilot encodes them: PX4 copies their bytes into the float field, ArduPilot
casts them (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE / _C_CAST).
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as M

from swarmctl.vehicle.types import CommandTimeout

RETRY_S = 0.5
_INT_FORMATS = {
    M.MAV_PARAM_TYPE_UINT8: "<B",
    M.MAV_PARAM_TYPE_INT8: "<b",
    M.MAV_PARAM_TYPE_UINT16: "<H",
    M.MAV_PARAM_TYPE_INT16: "<h",
    M.MAV_PARAM_TYPE_UINT32: "<I",
    M.MAV_PARAM_TYPE_INT32: "<i",
}


def encode(value: float, ptype: int, bytewise: bool) -> float:
    """The value as it goes into PARAM_SET.param_value."""
    fmt = _INT_FORMATS.get(ptype)
    if fmt is None or not bytewise:
        return float(value)
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return float(struct.unpack("<f", raw)[0])


def decode(wire: float, ptype: int, bytewise: bool) -> float:
    """PARAM_VALUE.param_value as the number it stands for."""
    fmt = _INT_FORMATS.get(ptype)
    if fmt is None or not bytewise:
        return float(wire)
    raw = struct.pack("<f", wire)
    return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


Send = Callable[[bytes, float, int], None]


class ParamClient:
    """One parameter operation at a time per name; answers come through ``on_value``."""

    def __init__(
        self, send_read: Callable[[bytes], None], send_set: Send, bytewise: Callable[[], bool]
    ):
        """``bytewise``: whether the autopilot heard so far encodes integers bytewise."""
        self._send_read, self._send_set, self._bytewise = send_read, send_set, bytewise
        self._waiting: dict[str, asyncio.Future[tuple[float, int]]] = {}
        self._locks: dict[str, asyncio.Lock] = {}

    def on_value(self, msg: M.MAVLink_param_value_message) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        fut = self._waiting.get(name)
        if fut is not None and not fut.done():
            fut.set_result((msg.param_value, msg.param_type))

    async def read(self, name: str, ptype: int, timeout_s: float) -> float:
        """(``ptype``: unused, the PARAM_VALUE echo says the type.)"""
        return await self._exchange(name, lambda: self._send_read(name.encode()), timeout_s)

    async def write(self, name: str, value: float, ptype: int, timeout_s: float) -> float:
        """Set ``name``; returns the value the autopilot echoes (it may keep the old one)."""
        wire = encode(value, ptype, self._bytewise())
        return await self._exchange(
            name, lambda: self._send_set(name.encode(), wire, ptype), timeout_s
        )

    async def _exchange(self, name: str, send: Callable[[], None], timeout_s: float) -> float:
        async with self._locks.setdefault(name, asyncio.Lock()):
            loop = asyncio.get_running_loop()
            fut: asyncio.Future[tuple[float, int]] = loop.create_future()
            self._waiting[name] = fut
            deadline = loop.time() + timeout_s
            try:
                while not fut.done() and loop.time() < deadline:
                    send()
                    with contextlib.suppress(TimeoutError):
                        wait = max(0.0, min(RETRY_S, deadline - loop.time()))
                        await asyncio.wait_for(asyncio.shield(fut), wait)
            finally:
                self._waiting.pop(name, None)
            if not fut.done():
                fut.cancel()
                raise CommandTimeout(f"parameter {name}: no answer within {timeout_s:g} s")
            wire, ptype = fut.result()
            return decode(wire, ptype, self._bytewise())
