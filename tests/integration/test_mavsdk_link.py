"""MavsdkLink (MAVSDK 4.x, PX4 offboard) against the sitl_mock PX4 personality on loopback.

Deadlines carry generous margins for a loaded 2-core CI machine; nothing here asserts how
fast the vehicle flies, only that each behaviour happens before its deadline.
"""

from __future__ import annotations

import asyncio
import dataclasses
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
from swarmctl.vehicle.settings import LinkSettings
from swarmctl.vehicle.types import (
    CommandDenied,
    CommandTimeout,
    FlightMode,
    LandedState,
    LinkLost,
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
            "yaw_deg": math.degrees(ap.kin.yaw) % 360.0,
            "takeoff_alt": ap.params.get("MIS_TAKEOFF_ALT"),
        }

    return fleet.call(read)


def switch_mode(fleet: FleetThread, i: int, behaviour: Behaviour) -> None:
    """Someone else (an RC pilot, a failsafe) puts vehicle ``i`` in ``behaviour``'s mode."""

    def switch() -> None:
        ap = fleet.server.fleet.vehicles[i].ap
        ap.set_behaviour(behaviour, fleet.server.clock(), checks=False)

    fleet.call(switch)


def set_yaw(fleet: FleetThread, i: int, yaw_deg: float) -> None:
    """Turn vehicle ``i`` on the spot (as wind or a pilot's stick would)."""

    def turn() -> None:
        ap = fleet.server.fleet.vehicles[i].ap
        ap.kin = dataclasses.replace(ap.kin, yaw=math.radians(yaw_deg))

    fleet.call(turn)


def yaw_error(a_deg: float, b_deg: float) -> float:
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0)


class FailingSends:
    """Stands in for MAVSDK's blocking Offboard plugin: the next send raises ``error``."""

    def __init__(self, plugin: Any) -> None:
        self.plugin = plugin
        self.error: BaseException | None = None

    def set_velocity_ned(self, setpoint: Any) -> Any:
        if self.error is not None:
            error, self.error = self.error, None
            raise error
        return self.plugin.set_velocity_ned(setpoint)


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
    """Vehicle 1 (home 5 m east of the fleet origin) flies east 2, north -1 m/s for 4 s,
    holding the heading it had when velocity control began.

    Tolerance of the measured ground velocity, 0.3 m/s per axis: after 1.5 s the mock's
    first-order velocity lag (tau 0.25 s, 4 m/s^2) has settled to well under 1 %; what is
    left is the arrival-time jitter of the two telemetry samples (stamped on receipt, at
    most ~0.2 s each on a loaded machine) over a >= 2 s window: 2.24 m/s * 0.4 s / 2 s.
    """

    async def main() -> None:
        with mock_fleet(Personality.PX4, count=2) as fleet:
            mine = msgspec.structs.replace(settings, vehicle_sysid=2)
            async with connected(fleet.ports[1], mine) as link:
                assert link.system_id == 2 and link.own_ids == (2, 191)  # onboard computer
                await airborne(link, 4.0)
                assert truth(fleet, 1)["takeoff_alt"] == 2.5  # MIS_TAKEOFF_ALT put back
                t = link.latest
                assert t is not None and t.armed and t.landed is not LandedState.ON_GROUND
                # frame: swarm ENU about the fleet origin, not the vehicle's home/EKF origin
                assert t.position.east_m == pytest.approx(5.0, abs=0.3)
                assert t.position.north_m == pytest.approx(0.0, abs=0.3)
                assert abs(t.altitude_rel_m - 4.0) <= settings.altitude_tolerance_m + 0.1
                assert t.gps_fix >= 3 and t.satellites > 0 and 0.5 < t.battery_remaining <= 1

                set_yaw(fleet, 1, 90.0)  # facing east when velocity control begins
                await until(lambda: yaw_error(link.latest.heading_deg, 90.0) < 1.5, 3.0, "east")
                att = link.latest.attitude  # ATTITUDE, for a camera's pixel sightings
                assert att is not None and yaw_error(math.degrees(att.yaw), 90.0) < 1.5
                await link.set_guided()
                set_yaw(fleet, 1, 180.0)  # pushed round: the latched heading brings it back
                await fly(link, 2.0, -1.0, 1.5)
                first = link.latest
                await fly(link, 2.0, -1.0, 2.5)
                last = link.latest
                assert yaw_error(truth(fleet, 1)["yaw_deg"], 90.0) < 1.0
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
                with pytest.raises(CommandDenied) as refused:
                    await link.disarm()  # in the air: PX4 refuses
                assert (refused.value.command, refused.value.result) == (
                    "COMPONENT_ARM_DISARM",
                    "DENIED",  # MAVSDK reports PX4's TEMPORARILY_REJECTED as COMMAND_DENIED
                )
                assert truth(fleet, 1)["behaviour"] is Behaviour.LAND

    asyncio.run(main())


def test_watchdog_zeroes_a_stale_setpoint(mock_fleet, settings: LinkSettings) -> None:
    """The controller stops refreshing: zero velocity is streamed, PX4 stays in OFFBOARD.

    One stream period fails on the way (an exception that is not MAVSDK's): the thread
    carries on, so the zero still goes out; MAVSDK would otherwise repeat 2 m/s forever.
    Then land() straight from OFFBOARD, not through Hold.
    """

    async def main() -> None:
        with mock_fleet(Personality.PX4) as fleet:
            async with connected(fleet.ports[0], settings) as link:
                await airborne(link)
                await link.set_guided()
                link.set_velocity_enu(2.0, 0.0, 0.0)
                await until(lambda: link.latest.speed_h_m_s > 1.8, 5.0, "flying at 2 m/s")
                sends = link._stream._plugin = FailingSends(link._stream._plugin)
                sends.error = RuntimeError("injected")
                link.set_velocity_enu(2.0, 0.0, 0.0)  # last refresh
                deadline = settings.setpoint_timeout_s + 1.0 + MARGIN_S  # 1 s to brake
                await until(lambda: link.latest.speed_h_m_s < 0.1, deadline, "stale stop")
                await asyncio.sleep(settings.setpoint_timeout_s + 0.5)  # offboard-loss time
                mock = truth(fleet, 0)
                assert mock["velocity_setpoint"] == (0.0, 0.0, 0.0)  # our zero, not a failsafe
                assert mock["behaviour"] is Behaviour.GUIDED and mock["failsafe"] is None
                assert link.latest.mode is FlightMode.GUIDED and mock["speed_h"] < 0.1
                assert link._guard.stale_periods > 0
                assert sends.error is None and link.setpoint_errors == 1 and link.streaming

                stream = link.telemetry()

                async def fly_north() -> None:  # a fresh setpoint flies again
                    async for t in stream:
                        if t.velocity.north_m > 1.0:
                            return
                        link.set_velocity_enu(0.0, 1.5, 0.0)

                await asyncio.wait_for(fly_north(), 5.0)

                stops = []  # Offboard.stop() means Hold: land must not go through it
                stop = link._offboard.stop
                link._offboard.stop = lambda: (stops.append(1), stop())[1]
                await link.land()
                assert not stops and not link.streaming
                assert truth(fleet, 0)["behaviour"] is Behaviour.LAND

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


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_dead_setpoint_thread_is_caught_zero_and_hold(mock_fleet, settings: LinkSettings) -> None:
    """The stream thread dies mid-flight (here: SystemExit out of a send): the supervisor
    on the loop sends zero through the async plugin and puts PX4 in Hold at once, instead
    of leaving MAVSDK to repeat the last live setpoint; set_guided() starts a new thread."""

    async def main() -> None:
        with mock_fleet(Personality.PX4) as fleet:
            async with connected(fleet.ports[0], settings) as link:
                await airborne(link)
                await link.set_guided()
                link.set_velocity_enu(2.0, 0.0, 0.0)
                await until(lambda: truth(fleet, 0)["speed_h"] > 1.5, 5.0, "flying east")
                sends = link._stream._plugin = FailingSends(link._stream._plugin)
                sends.error = SystemExit()  # not an Exception: ends the thread
                await until(lambda: not link._stream.alive, 2.0, "thread dead")
                died = time.monotonic()
                link.set_velocity_enu(2.0, 0.0, 0.0)  # a live controller: must not matter
                await until(
                    lambda: truth(fleet, 0)["behaviour"] is Behaviour.HOVER,
                    1.0 + MARGIN_S,
                    "Hold after the thread died",
                )
                assert time.monotonic() - died < settings.setpoint_timeout_s + MARGIN_S
                assert link.control_lost and not link.streaming
                await until(lambda: truth(fleet, 0)["speed_h"] < 0.1, 3.0, "stopped")

                link._stream._plugin = sends.plugin
                await link.set_guided()  # back in control, on a new thread
                assert link._stream.alive and link.streaming and not link.control_lost
                await asyncio.wait_for(fly(link, 0.0, 1.5, 1.0), 5.0)
                assert truth(fleet, 0)["velocity_setpoint"] == pytest.approx((1.5, 0.0, 0.0))

    asyncio.run(main())


def test_someone_else_takes_the_vehicle(mock_fleet, settings: LinkSettings) -> None:
    """A pilot or failsafe switches to RTL while we stream: the stream stops and the
    controller is ignored until set_guided(); a later switch back to OFFBOARD finds no
    live setpoint to jump into; close() leaves their RTL alone (no Offboard.stop = Hold)."""

    async def main() -> None:
        with mock_fleet(Personality.PX4) as fleet:
            async with connected(fleet.ports[0], settings) as link:
                await airborne(link)
                heading = link._state.heading_deg
                link._state.heading_deg = math.nan  # as before the first heading arrives
                with pytest.raises(NotReady, match="heading"):
                    await link.set_guided()  # it would yaw to north
                assert not link.streaming and truth(fleet, 0)["behaviour"] is not Behaviour.GUIDED
                link._state.heading_deg = heading

                await link.set_guided()
                link.set_velocity_enu(2.0, 0.0, 0.0)
                await until(lambda: truth(fleet, 0)["speed_h"] > 1.5, 5.0, "flying east")
                switch_mode(fleet, 0, Behaviour.RTL)
                await asyncio.wait_for(fly(link, 2.0, 0.0, 0.1), 1.0)
                await until(lambda: link.control_lost, 2.0 + MARGIN_S, "control lost")
                assert not link.streaming and link._state.mode is FlightMode.RTL
                sent = link._stream.sent
                await fly(link, 2.0, 0.0, 0.5)  # the controller carries on: ignored
                assert link._stream.sent == sent

                switch_mode(fleet, 0, Behaviour.GUIDED)  # back to OFFBOARD, not by us
                await fly(link, 2.0, 0.0, 1.5)
                mock = truth(fleet, 0)
                assert mock["velocity_setpoint"] in (None, (0.0, 0.0, 0.0))
                assert mock["speed_h"] < 0.5 and not link.streaming

                await link.set_guided()  # ours again
                assert link.streaming and not link.control_lost
                await fly(link, 0.0, 1.5, 1.0)
                assert truth(fleet, 0)["velocity_setpoint"] == pytest.approx((1.5, 0.0, 0.0))

                switch_mode(fleet, 0, Behaviour.RTL)
                await until(lambda: link.control_lost, 2.0 + MARGIN_S, "control lost again")
            assert truth(fleet, 0)["behaviour"] is Behaviour.RTL  # closed: still theirs
            await asyncio.sleep(0.5)
            assert truth(fleet, 0)["behaviour"] is Behaviour.RTL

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
    """PX4 without a position: not ready, arm and takeoff refused, yet the link is healthy
    (the vehicle is heard; only its positions stopped)."""

    async def main() -> None:
        with mock_fleet(Personality.PX4) as fleet:
            fleet.call(fleet.server.faults.gps_loss, 0)
            async with connected(fleet.ports[0], settings) as link:
                start = connected_at = time.monotonic()
                with pytest.raises(NotReady, match="global position"):
                    await link.wait_ready(2.0)
                assert time.monotonic() - start < 2.0 + MARGIN_S
                start = time.monotonic()
                with pytest.raises(CommandDenied) as refused:
                    await link.arm()
                assert (refused.value.command, refused.value.result) == (
                    "COMPONENT_ARM_DISARM",
                    "DENIED",
                )
                assert time.monotonic() - start < settings.command_timeout_s + MARGIN_S
                with pytest.raises(CommandDenied) as refused:
                    await link.takeoff(7.0)
                assert (refused.value.command, refused.value.result) == ("NAV_TAKEOFF", "DENIED")
                mock = truth(fleet, 0)
                assert not mock["armed"] and mock["takeoff_alt"] == 2.5  # put back
                # heard all along (heartbeats, GPS status...), though no position ever came
                await asyncio.sleep(
                    connected_at + settings.heartbeat_timeout_s + 0.5 - time.monotonic()
                )
                assert link.healthy and link.position_age_s == math.inf

    asyncio.run(main())


def test_command_timeout_when_the_vehicle_dies(mock_fleet) -> None:
    """Vehicle 0 killed mid-climb: the takeoff fails once it has been silent for
    heartbeat_timeout_s, not at takeoff_timeout_s; later commands fail fast (LinkLost).
    Vehicle 1's link closed mid-climb: its takeoff ends at once with LinkLost."""
    settings = msgspec.structs.replace(
        LinkSettings(origin=ORIGIN), command_timeout_s=4.0, takeoff_timeout_s=30.0
    )

    async def main() -> None:
        with mock_fleet(Personality.PX4, count=2) as fleet:
            async with (
                connected(fleet.ports[0], settings) as link,
                connected(fleet.ports[1], settings) as other,
            ):
                for each in (link, other):
                    await each.wait_ready(20.0)
                    await each.arm()
                climb = asyncio.create_task(link.takeoff(6.0))  # 4 s at 1.5 m/s
                closed = asyncio.create_task(other.takeoff(6.0))
                try:
                    await until(lambda: link.latest.altitude_rel_m > 1.0, 10.0, "climbing")
                    fleet.call(fleet.server.faults.kill, 0)
                    killed = time.monotonic()
                    await other.close()
                    with pytest.raises(LinkLost, match="closed"):
                        await asyncio.wait_for(closed, 1.0)
                    with pytest.raises(CommandTimeout, match="takeoff: vehicle silent") as err:
                        await climb
                    assert not isinstance(err.value, LinkLost)
                finally:
                    climb.cancel()
                    closed.cancel()
                took = time.monotonic() - killed
                assert took < settings.heartbeat_timeout_s + MARGIN_S < settings.takeoff_timeout_s
                assert not link.healthy
                for operation in (link.land, lambda: link.takeoff(5), link.set_guided, link.hold):
                    start = time.monotonic()
                    with pytest.raises(LinkLost):
                        await operation()
                    assert time.monotonic() - start < 0.5

    asyncio.run(main())


def test_a_bad_telemetry_item_is_skipped(settings: LinkSettings) -> None:
    """One item that cannot be applied is counted and skipped; the subscription goes on."""
    link = MavsdkLink("mavsdk:udpout://127.0.0.1:9", settings, time.monotonic)
    applied: list[int] = []

    async def items() -> AsyncIterator[int]:
        for i in (1, 2, 3):
            yield i

    def apply(i: int) -> None:
        if i == 2:
            raise ValueError("bad item")
        applied.append(i)

    follower = link._follower
    asyncio.run(follower._follow("test", items, apply))
    assert applied == [1, 3] and follower.bad_items == 1
