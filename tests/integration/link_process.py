"""A throwaway controller process for the "agent dies" test: flies east until killed.

    python tests/integration/link_process.py URL

Sets the autopilot's failsafe parameters as the agent does (``ensure_failsafe``), prints
``streaming`` once its vehicle is in velocity control, then refreshes an east 2 m/s
setpoint forever. The test SIGKILLs it: no goodbye, no clean shutdown.
"""

from __future__ import annotations

import asyncio
import sys

from swarmctl.geo import GeoOrigin
from swarmctl.vehicle.link import open_link
from swarmctl.vehicle.settings import LinkSettings


async def main(url: str) -> None:
    link = open_link(url, LinkSettings(origin=GeoOrigin(47.397742, 8.545594, 488.0)))
    await link.connect(10)
    checks = await link.ensure_failsafe(apply=True)  # as the agent does at connect
    assert all(c.ok for c in checks), [c.describe() for c in checks]
    await link.wait_ready(30)
    await link.arm()
    await link.takeoff(3.0)
    link.set_velocity_enu(2.0, 0.0, 0.0)
    await link.set_guided()
    print("streaming", flush=True)
    while True:
        link.set_velocity_enu(2.0, 0.0, 0.0)
        await asyncio.sleep(0.1)


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1]))
