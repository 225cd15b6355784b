"""MAVSDK 4.x (native binding, ``mavsdk.asyncio``) flies the PX4 personality.

MAVSDK connects with ``udpout://127.0.0.1:PORT``: it sends heartbeats first, and the mock
answers whoever last sent to it. Each test owns its Mavsdk instance and destroys it.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from mockharness import running_fleet

from sitl_mock.modes import Personality

pytestmark = pytest.mark.timeout(150)


@asynccontextmanager
async def mavsdk_systems(ports: list[int], timeout_s: float = 20.0) -> AsyncIterator[list[System]]:
    """One Mavsdk with a udpout connection per port; yields the systems sorted by id."""
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        for port in ports:
            await mavsdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        deadline = asyncio.get_running_loop().time() + timeout_s
        systems: list[System] = []
        while asyncio.get_running_loop().time() < deadline:
            systems = [
                s
                for s in await mavsdk.get_systems()
                if await s.has_autopilot() and await s.is_connected()
            ]
            if len(systems) == len(ports):
                break
            await asyncio.sleep(0.2)
        assert len(systems) == len(ports), "MAVSDK did not discover every vehicle"
        ids = [await s.get_system_id() for s in systems]
        yield [s for _, s in sorted(zip(ids, systems, strict=True), key=lambda p: p[0])]
    finally:
        mavsdk.destroy()


async def until(
    read: Callable[[], Awaitable[object]], ok: Callable[[object], bool], timeout_s: float, what: str
) -> object:
    """Poll ``read()`` until ``ok`` holds (MAVSDK getters return the latest telemetry)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    value = None
    while loop.time() < deadline:
        value = await read()
        if ok(value):
            return value
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}; last value {value!r}")


async def fly_mission(system: System) -> None:
    """Connect-health-arm-takeoff-offboard-hold-land, checking each step's effect.

    The plugins are destroyed explicitly, here, before their Mavsdk instance: left to the
    garbage collector, a plugin's ``__del__`` can run later on an executor thread, after
    ``Mavsdk.destroy()``, and the native library then aborts the whole process.
    """
    plugins = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    try:
        await _fly(*plugins)
    finally:
        for plugin in plugins:
            plugin.destroy()


async def _fly(tel: TelemetryAsync, action: ActionAsync, offboard: OffboardAsync) -> None:
    health = await until(
        tel.health,
        lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
        15,
        "health ok",
    )
    assert health.is_local_position_ok
    home = await until(tel.home, lambda h: not math.isnan(h.latitude_deg), 10, "home")
    assert home.absolute_altitude_m == pytest.approx(488.0, abs=0.01)
    assert await action.get_takeoff_altitude() == pytest.approx(2.5)  # MIS_TAKEOFF_ALT

    await action.arm()
    await until(tel.armed, bool, 5, "armed")
    await action.takeoff()
    await until(tel.in_air, bool, 10, "in air")
    pos = await until(tel.position, lambda p: p.relative_altitude_m > 2.2, 15, "takeoff alt")
    assert pos.relative_altitude_m == pytest.approx(2.5, abs=0.35)

    await offboard.set_velocity_ned(VelocityNedYaw(2.0, -1.0, 0.0, 0.0))
    await offboard.start()
    assert await until(tel.flight_mode, lambda m: m == FlightMode.OFFBOARD, 5, "offboard")
    # PX4's velocity loop against drag settles slowly (the mock flies as real PX4 on SIH:
    # ~85% of the setpoint after a few seconds): direction exact, speed most of the way
    vel = await until(tel.velocity_ned, lambda v: v.north_m_s > 1.7, 8, "offboard velocity")
    assert vel.east_m_s / vel.north_m_s == pytest.approx(-0.5, abs=0.05)

    await action.hold()
    await offboard.stop()
    await until(tel.flight_mode, lambda m: m == FlightMode.HOLD, 5, "hold")
    await until(
        tel.velocity_ned, lambda v: math.hypot(v.north_m_s, v.east_m_s) < 0.2, 8, "stopped in hold"
    )

    await action.land()
    await until(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 20, "on ground")
    await until(tel.armed, lambda a: not a, 10, "auto-disarm after landing")


def test_mavsdk_flies_the_px4_personality() -> None:
    async def main() -> None:
        with running_fleet(Personality.PX4) as fleet:
            async with mavsdk_systems(fleet.ports) as (system,):
                assert await system.get_system_id() == 1
                await asyncio.wait_for(fly_mission(system), 100)

    asyncio.run(main())


def test_mavsdk_flies_three_vehicles_at_once() -> None:
    async def main() -> None:
        with running_fleet(Personality.PX4, count=3) as fleet:
            async with mavsdk_systems(fleet.ports) as systems:
                assert [await s.get_system_id() for s in systems] == [1, 2, 3]
                await asyncio.wait_for(asyncio.gather(*(fly_mission(s) for s in systems)), 120)
            states = fleet.call(
                lambda: [
                    (v.ap.armed, v.ap.kin.on_ground, v.ap.kin.pos)
                    for v in fleet.server.fleet.vehicles
                ]
            )
        for armed, on_ground, pos in states:
            assert not armed and on_ground
            assert pos[0] > 1.0 and pos[1] < -0.4  # each one flew its north-west leg

    asyncio.run(main())
