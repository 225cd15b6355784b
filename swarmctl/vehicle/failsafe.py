"""Checking the autopilot failsafe parameters this controller relies on.

When an agent dies, the autopilot's own timeouts are the last line: the drone must brake
within about a second and then hover. Each autopilot's profile names the parameters that
make it so (``autopilots``; docs/real_drones.md says why those values); each adapter
reads them at connect and sets them (``link.autopilot_failsafe: set``) or only warns
(``verify``).
"""

from __future__ import annotations

from typing import Protocol

from swarmctl.vehicle.autopilots.base import FailsafeParam, ParamType
from swarmctl.vehicle.types import FailsafeCheck, VehicleError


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
