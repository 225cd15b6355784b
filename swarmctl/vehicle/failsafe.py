"""The autopilot failsafe parameters this controller relies on, per autopilot.

When an agent dies, the autopilot's own timeouts are the last line: the drone must brake
within about a second and then hover. These are the parameters that make it so, with the
values chosen (README "Connecting a real drone" says why); each adapter reads them at
connect and sets them (``link.autopilot_failsafe: set``) or only warns (``verify``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

from swarmctl.vehicle.settings import LinkOptions
from swarmctl.vehicle.types import Autopilot, FailsafeCheck, VehicleError

PX4_HOLD_ON_OFFBOARD_LOSS = 5  # COM_OBL_RC_ACT: 5 = Hold (0, the default, is Position mode)


class ParamType(enum.IntEnum):
    """MAV_PARAM_TYPE of the parameters used here."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True, slots=True)
class FailsafeParam:
    name: str
    value: float
    ptype: ParamType
    why: str


def failsafe_params(autopilot: Autopilot, options: LinkOptions) -> list[FailsafeParam]:
    """What a dead controller leaves to the autopilot: stop within a second, then hover."""
    if autopilot is Autopilot.ARDUPILOT:
        return [
            FailsafeParam(
                "GUID_TIMEOUT", options.guided_timeout_s, ParamType.REAL32,
                "GUIDED brakes this long after the last velocity setpoint",
            ),
        ]  # fmt: skip
    if autopilot is Autopilot.PX4:
        return [
            FailsafeParam(
                "COM_OF_LOSS_T", options.offboard_loss_timeout_s, ParamType.REAL32,
                "offboard loss is declared this long after the last setpoint",
            ),
            FailsafeParam(
                "COM_OBL_RC_ACT", PX4_HOLD_ON_OFFBOARD_LOSS, ParamType.INT32,
                "after offboard loss: Hold (the default 0, Position mode, sinks without RC)",
            ),
        ]  # fmt: skip
    return []


class Params(Protocol):
    """One adapter's parameter access (pymavlink's ParamClient, MAVSDK's param plugin);
    both return the value the autopilot reports afterwards. ``ptype`` is the type the
    parameter has (MAVSDK reads each type with its own call; MAVLink's echo carries it)."""

    async def read(self, name: str, ptype: ParamType, timeout_s: float) -> float: ...
    async def write(self, name: str, value: float, ptype: ParamType, timeout_s: float) -> float: ...


async def check_failsafe(
    params: Params, wanted: list[FailsafeParam], apply: bool, timeout_s: float
) -> list[FailsafeCheck]:
    """Read each parameter, write the ones that differ (with ``apply``), report all; one
    that cannot be read or written is reported unreadable."""
    out = []
    for p in wanted:
        try:
            found = await params.read(p.name, p.ptype, timeout_s)
            applied = False
            if apply and not FailsafeCheck(p.name, p.value, found).ok:
                found = await params.write(p.name, p.value, p.ptype, timeout_s)
                applied = FailsafeCheck(p.name, p.value, found).ok
        except VehicleError:
            out.append(FailsafeCheck(p.name, p.value, None, False, p.why))
            continue
        out.append(FailsafeCheck(p.name, p.value, found, applied, p.why))
    return out
