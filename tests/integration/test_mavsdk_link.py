"""MavsdkLink (MAVSDK 4.x, PX4 offboard) against the sitl_mock PX4 personality on loopback.

Deadlines carry generous margins for a loaded 2-core CI machine; nothing here asserts how
fast the vehicle flies, only that each behaviour happens before its deadline.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import msgspec
import pytest

from sitl_mock.modes import Behaviour, Personality
from sitl_mock.server import FleetThread
from swarmctl.vehicle.link import open_link
from swarmctl.vehicle.mavsdk_link import MavsdkLink
from swarmctl.vehicle.types import (
    CommandDenied,
    CommandTimeout,
    FlightMode,
    LandedState,
    LinkSettings,
    NoHeartbeat,
    NotReady,
    VehicleError,
)

from .conftest import ORIGIN

pytestmark = pytest.mark.timeout(90)

REPO = Path(__file__).resolve().parents[2]
CHILD = Path(__file__).with_name("link_process.py")  # flies east until SIGKILLed
MARGIN_S = 3.0  # scheduling slack on a loaded CI machine, added to every deadline


@asynccontextmanager
async def connected(port: int, settings: LinkSettings) -> AsyncIterator[MavsdkLink]:
    link = MavsdkLink(f"mavsdk:udpout://127.0.0.1:{port}", settings, time.monotonic)
    try:
        await link.connect(10.0)
        yield link
    finally:
        await link.close()


async def airborne(link: MavsdkLink, altitude_m: float = 3.0) -> None:
    await link.wait_ready(20.0)
    await link.arm()
    await link.takeoff(altitude_m)


async def until(ok: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Seconds until ``ok()`` holds; AssertionError after ``timeout_s``."""
    start = time.monotonic()
    while not ok():
        if time.monotonic() - start > timeout_s:
            raise AssertionError(f"{what} not within {timeout_s:g} s")
        await asyncio.sleep(0.05)
    return time.monotonic() - start


async def fly(link: MavsdkLink, east: float, north: float, seconds: float) -> None:
    """Refresh a velocity setpoint at 10 Hz, as the agent's controller does."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.set_velocity_enu(east, north, 0.0)
        await asyncio.sleep(0.1)


def truth(fleet: FleetThread, i: int) -> dict[str, Any]:
    """The mock's own view of vehicle ``i`` (read on the mock's loop)."""

    def read() -> dict[str, Any]:
        ap = fleet.server.fleet.vehicles[i].ap
        vel = ap.kin.ground_vel
        return {
            "behaviour": ap.behaviour,
            "failsafe": ap.failsafe,
            "pos_ned": ap.kin.pos,
            "speed_h": math.hypot(vel[0], vel[1]),
            "velocity_setpoint": ap.nav.velocity,
            "armed": ap.armed,
        }

    return fleet.call(read)


def test_scheme_and_url() -> None:
    settings = LinkSettings(origin=ORIGIN)
    assert isinstance(open_link("mavsdk:udpout://127.0.0.1:14540", settings), MavsdkLink)
    with pytest.raises(ValueError, match="mavsdk:SCHEME://ADDRESS"):
        MavsdkLink("mavsdk:127.0.0.1:14540", settings, time.monotonic)

    async def bad_url() -> None:
        link = MavsdkLink("mavsdk:bogus://127.0.0.1:9", settings, time.monotonic)
        with pytest.raises(VehicleError, match="cannot open") as err:
            await link.connect(2.0)
        assert not isinstance(err.value, NoHeartbeat)
        await link.close()

    asyncio.run(bad_url())


def test_flies_a_velocity_in_the_swarm_frame(mock_fleet, settings: LinkSettings) -> None:
    """Vehicle 1 (home 5 m east of the fleet origin) flies east 2, north -1 m/s for 4 s.

    Tolerance of the measured ground velocity, 0.3 m/s per axis: after 1.5 s the mock's
    first-order velocity lag (tau 0.25 s, 4 m/s^2) has settled to well under 1 %; what is
    left is the arrival-time jitter of the two telemetry samples (stamped on receipt, at
    most ~0.2 s each on a loaded machine) over a >= 2 s window: 2.24 m/s * 0.4 s / 2 s.
    """

    async def main() -> None:
        with mock_fleet(Personality.PX4, count=2) as fleet:
            async with connected(fleet.ports[1], settings) as link:
                assert link.system_id == 2
                await airborne(link, 4.0)
                t = link.latest
                assert t is not None and t.armed and t.landed is not LandedState.ON_GROUND
                # frame: swarm ENU about the fleet origin, not the vehicle's home/EKF origin
                assert t.position.east_m == pytest.approx(5.0, abs=0.3)
                assert t.position.north_m == pytest.approx(0.0, abs=0.3)
                assert abs(t.altitude_rel_m - 4.0) <= settings.altitude_tolerance_m + 0.1
                assert t.gps_fix >= 3 and t.satellites > 0 and 0.5 < t.battery_remaining <= 1

                await link.set_guided()
                await fly(link, 2.0, -1.0, 1.5)
                first = link.latest
                await fly(link, 2.0, -1.0, 2.5)
                last = link.latest
                assert first is not None and last is not None
                assert last.mode is FlightMode.GUIDED
                dt = last.time_s - first.time_s
                assert dt >= 2.0
                v_e = (last.position.east_m - first.position.east_m) / dt
                v_n = (last.position.north_m - first.position.north_m) / dt
                assert v_e == pytest.approx(2.0, abs=0.3) and v_n == pytest.approx(-1.0, abs=0.3)
                assert last.velocity.east_m == pytest.approx(2.0, abs=0.15)
                assert last.velocity.north_m == pytest.approx(-1.0, abs=0.15)
                assert abs(last.position.up_m - first.position.up_m) < 0.3  # up = 0 held

                await link.hold()
                await until(lambda: link.latest.speed_h_m_s < 0.05, 8.0, "stopped in hold")
                await asyncio.sleep(0.3)  # a fresh snapshot after the stop
                t = link.latest
                mock = truth(fleet, 1)
                assert mock["behaviour"] is Behaviour.HOVER and t.mode is FlightMode.HOLD
                # telemetry (mock NED -> geodetic -> MAVSDK -> ENU) matches the mock's truth;
                # vehicle 1's EKF origin is its spawn point, 5 m east of the fleet origin
                n, e, d = mock["pos_ned"]
                assert t.position.east_m == pytest.approx(5.0 + e, abs=0.05)
                assert t.position.north_m == pytest.approx(n, abs=0.05)
                assert t.position.up_m == pytest.approx(-d, abs=0.05)
                assert e > 5.0 and n < -2.5  # it really went east and south

                await link.rtl()
                await until(lambda: link.latest.mode is FlightMode.RTL, 2.0, "RTL in telemetry")
                await link.land()
                with pytest.raises(CommandDenied, match="disarm refused"):
                    await link.disarm()  # in the air: PX4 refuses
                assert truth(fleet, 1)["behaviour"] is Behaviour.LAND

    asyncio.run(main())


def test_watchdog_zeroes_a_stale_setpoint(mock_fleet, settings: LinkSettings) -> None:
    """The controller stops refreshing: zero velocity is streamed, PX4 stays in OFFBOARD."""

    async def main() -> None:
        with mock_fleet(Personality.PX4) as fleet:
            async with connected(fleet.ports[0], settings) as link:
                await airborne(link)
                await link.set_guided()
                link.set_velocity_enu(2.0, 0.0, 0.0)
                await until(lambda: link.latest.speed_h_m_s > 1.8, 5.0, "flying at 2 m/s")
                link.set_velocity_enu(2.0, 0.0, 0.0)  # last refresh
                deadline = settings.setpoint_timeout_s + 1.0 + MARGIN_S  # 1 s to brake
                await until(lambda: link.latest.speed_h_m_s < 0.1, deadline, "stale stop")
                await asyncio.sleep(settings.setpoint_timeout_s + 0.5)  # offboard-loss time
                mock = truth(fleet, 0)
                assert mock["velocity_setpoint"] == (0.0, 0.0, 0.0)  # our zero, not a failsafe
                assert mock["behaviour"] is Behaviour.GUIDED and mock["failsafe"] is None
                assert link.latest.mode is FlightMode.GUIDED and mock["speed_h"] < 0.1
                assert link._guard.stale_periods > 0

                stream = link.telemetry()

                async def fly_north() -> None:  # a fresh setpoint flies again
                    async for t in stream:
                        if t.velocity.north_m > 1.0:
                            return
                        link.set_velocity_enu(0.0, 1.5, 0.0)

                await asyncio.wait_for(fly_north(), 5.0)

            async def rest() -> list[object]:
                return [t async for t in stream]

            await asyncio.wait_for(rest(), 5.0)  # the stream ends with the link, no hang

    asyncio.run(main())


def test_watchdog_holds_while_the_event_loop_is_stuck(mock_fleet, settings: LinkSettings) -> None:
    """MAVSDK re-sends setpoints from its own thread; ours must too, or it would fly on."""

    async def main() -> None:
        with mock_fleet(Personality.PX4) as fleet:
            async with connected(fleet.ports[0], settings) as link:
                await airborne(link)
                await link.set_guided()
                link.set_velocity_enu(2.0, 0.0, 0.0)
                await until(lambda: truth(fleet, 0)["speed_h"] > 1.8, 5.0, "flying at 2 m/s")
                link.set_velocity_enu(2.0, 0.0, 0.0)
                start = time.monotonic()  # from here on the loop is blocked (a stuck agent)
                deadline = start + settings.setpoint_timeout_s + 1.0 + MARGIN_S
                while (mock := truth(fleet, 0))["speed_h"] > 0.1:
                    assert time.monotonic() < deadline, "stale setpoint still flown"
                    time.sleep(0.05)
                time.sleep(settings.setpoint_timeout_s + 0.5)
                mock = truth(fleet, 0)
                assert mock["behaviour"] is Behaviour.GUIDED and mock["failsafe"] is None
                assert mock["velocity_setpoint"] == (0.0, 0.0, 0.0) and mock["speed_h"] < 0.1

    asyncio.run(main())


def test_killed_link_process_lets_px4_failsafe_fire(mock_fleet, tmp_path: Path) -> None:
    """SIGKILL the process streaming offboard setpoints: PX4's COM_OF_LOSS_T (1 s) -> Hold."""
    with mock_fleet(Personality.PX4) as fleet:
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
        }
        args = [sys.executable, str(CHILD), f"mavsdk:udpout://127.0.0.1:{fleet.ports[0]}"]
        with open(tmp_path / "child.log", "wb") as log:
            child = subprocess.Popen(args, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60.0
            while not (
                (m := truth(fleet, 0))["behaviour"] is Behaviour.GUIDED and m["speed_h"] > 0.5
            ):
                if child.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(
                        f"child never flew offboard:\n{(tmp_path / 'child.log').read_text()}"
                    )
                time.sleep(0.1)
            child.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            child.wait(10.0)
            while (m := truth(fleet, 0))["behaviour"] is not Behaviour.HOVER:
                assert time.monotonic() - killed < 1.0 + MARGIN_S, "no offboard-loss failsafe"
                time.sleep(0.05)
            assert m["failsafe"] == "offboard signal lost" and m["armed"]
        finally:
            if child.poll() is None:
                child.kill()
            child.wait(10.0)


def test_no_heartbeat_within_the_deadline(settings: LinkSettings) -> None:
    async def main() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
            silent.bind(("127.0.0.1", 0))
            link = MavsdkLink(
                f"mavsdk:udpout://127.0.0.1:{silent.getsockname()[1]}", settings, time.monotonic
            )
            start = time.monotonic()
            try:
                with pytest.raises(NoHeartbeat, match=r"within 1\.5 s"):
                    await link.connect(1.5)
                assert time.monotonic() - start < 1.5 + MARGIN_S
            finally:
                await link.close()
            silent.settimeout(1.0)
            assert silent.recv(512)  # MAVSDK did talk to it: the silence was the vehicle's

    asyncio.run(main())


def test_only_px4_is_accepted(mock_fleet, settings: LinkSettings) -> None:
    async def main() -> None:
        with mock_fleet(Personality.ARDUCOPTER) as fleet:
            link = MavsdkLink(
                f"mavsdk:udpout://127.0.0.1:{fleet.ports[0]}", settings, time.monotonic
            )
            with pytest.raises(VehicleError, match="PX4 only") as err:
                await link.connect(10.0)
            assert not isinstance(err.value, NoHeartbeat)
            await link.close()

    asyncio.run(main())


def test_arm_denied_without_gps(mock_fleet, settings: LinkSettings) -> None:
    async def main() -> None:
        with mock_fleet(Personality.PX4) as fleet:
            fleet.call(fleet.server.faults.gps_loss, 0)
            async with connected(fleet.ports[0], settings) as link:
                start = time.monotonic()
                with pytest.raises(NotReady, match="global position"):
                    await link.wait_ready(2.0)
                assert time.monotonic() - start < 2.0 + MARGIN_S
                start = time.monotonic()
                with pytest.raises(CommandDenied, match="arm refused: COMMAND_DENIED"):
                    await link.arm()
                assert time.monotonic() - start < settings.command_timeout_s + MARGIN_S
                assert not truth(fleet, 0)["armed"]

    asyncio.run(main())


def test_command_timeout_when_the_vehicle_dies(mock_fleet) -> None:
    """Killed mid-takeoff: the climb, then land and offboard, time out within deadlines."""
    settings = msgspec.structs.replace(
        LinkSettings(origin=ORIGIN), command_timeout_s=4.0, takeoff_timeout_s=5.0
    )

    async def main() -> None:
        with mock_fleet(Personality.PX4) as fleet:
            async with connected(fleet.ports[0], settings) as link:
                await link.wait_ready(20.0)
                await link.arm()
                start = time.monotonic()
                climb = asyncio.create_task(link.takeoff(20.0))  # 13 s at 1.5 m/s
                try:
                    await until(lambda: link.latest.altitude_rel_m > 1.0, 10.0, "climbing")
                    fleet.call(fleet.server.faults.kill, 0)
                    with pytest.raises(CommandTimeout, match="takeoff"):
                        await climb
                finally:
                    climb.cancel()
                assert time.monotonic() - start < settings.takeoff_timeout_s + MARGIN_S
                # takeoff: MAVSDK's parameter write fails as PARAMETER_ERROR on silence
                for operation in (link.land, lambda: link.takeoff(5), link.set_guided, link.hold):
                    start = time.monotonic()
                    with pytest.raises(CommandTimeout):
                        await operation()
                    assert time.monotonic() - start < settings.command_timeout_s + MARGIN_S
                await until(
                    lambda: not link.healthy, settings.heartbeat_timeout_s + MARGIN_S, "unhealthy"
                )

    asyncio.run(main())
