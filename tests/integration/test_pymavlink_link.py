"""The pymavlink adapter against sitl_mock, ArduCopter and PX4 personalities, over UDP.

Deadlines in these tests are behavioural (a failsafe must act within its timeout plus a
margin for a loaded 2-core CI machine), never speed measurements.
"""

from __future__ import annotations

import asyncio
import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sitl_mock.modes import Personality
from swarmctl.vehicle.link import open_link
from swarmctl.vehicle.types import (
    Autopilot,
    CommandDenied,
    CommandTimeout,
    FlightMode,
    LinkLost,
    NoHeartbeat,
    NotReady,
)

pytestmark = pytest.mark.timeout(120)
REPO = Path(__file__).resolve().parents[2]
BOTH = pytest.mark.parametrize("personality", [Personality.ARDUCOPTER, Personality.PX4])
EXPECTED = {Personality.ARDUCOPTER: Autopilot.ARDUPILOT, Personality.PX4: Autopilot.PX4}


def read_line(proc: subprocess.Popen, timeout_s: float) -> str:
    """One line of the child's stdout, or '' if none came in time (never blocks forever)."""
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    return lines[0].strip() if lines else ""


def url(port: int) -> str:
    return f"udpout:127.0.0.1:{port}"


async def airborne(link, altitude_m: float = 3.0) -> None:
    await link.connect(10)
    await link.wait_ready(30)
    await link.arm()
    await link.takeoff(altitude_m)
    await link.set_guided()


async def fly(link, east: float, north: float, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        link.set_velocity_enu(east, north, 0.0)
        await asyncio.sleep(0.05)


@BOTH
def test_ready_arm_takeoff_and_fly_a_swarm_frame_velocity(mock_fleet, settings, personality):
    async def main():
        with mock_fleet(personality) as f:
            link = open_link(url(f.ports[0]), settings)
            try:
                await airborne(link)
                assert link.autopilot is EXPECTED[personality] and link.system_id == 1
                await asyncio.sleep(0.3)  # a telemetry snapshot taken after the mode change
                t = link.latest
                assert t.armed and t.mode is FlightMode.GUIDED
                assert t.altitude_rel_m == pytest.approx(3.0, abs=settings.altitude_tolerance_m)
                await fly(link, 2.0, -1.0, 1.5)  # lag and acceleration ramp are over
                start = link.latest
                await fly(link, 2.0, -1.0, 3.0)
                end = link.latest
            finally:
                await link.close()
        dt = end.vehicle_time_s - start.vehicle_time_s  # the autopilot's clock: no jitter
        # Steady state: the mock tracks the velocity exactly, so the displacement is v * dt
        # up to GLOBAL_POSITION_INT's 1e-7 deg rounding (1 cm) and one physics tick (25 Hz).
        assert end.position.east_m - start.position.east_m == pytest.approx(2.0 * dt, abs=0.1)
        assert end.position.north_m - start.position.north_m == pytest.approx(-1.0 * dt, abs=0.1)
        assert end.velocity.east_m == pytest.approx(2.0, abs=0.05)
        assert end.velocity.north_m == pytest.approx(-1.0, abs=0.05)
        assert abs(end.position.up_m - start.position.up_m) < 0.2
        # the attitude with the position (ATTITUDE within 250 ms of it): level in steady
        # flight, yaw as GLOBAL_POSITION_INT's heading (a camera's pixels need both)
        assert end.attitude is not None
        assert abs(end.attitude.roll) < 0.02 and abs(end.attitude.pitch) < 0.02
        yaw_deg = math.degrees(end.attitude.yaw) % 360
        assert abs((yaw_deg - end.heading_deg + 180) % 360 - 180) < 1.0

    asyncio.run(main())


@BOTH
def test_stale_controller_gets_zero_velocity_not_its_last_setpoint(
    mock_fleet, settings, personality
):
    async def main():
        with mock_fleet(personality) as f:
            link = open_link(url(f.ports[0]), settings)
            try:
                await airborne(link)
                await fly(link, 3.0, 0.0, 3.0)
                assert link.latest.speed_h_m_s > 2.5
                stopped_refreshing = time.monotonic()
                # the controller goes quiet; the link keeps streaming, but zeros
                while link.latest.speed_h_m_s > 0.2:
                    assert time.monotonic() - stopped_refreshing < settings.setpoint_timeout_s + 3
                    await asyncio.sleep(0.05)
                assert time.monotonic() - stopped_refreshing > settings.setpoint_timeout_s - 0.1
                await asyncio.sleep(4.0)  # longer than ArduCopter's 3 s GUIDED timeout
                assert link.latest.mode is FlightMode.GUIDED and link.latest.speed_h_m_s < 0.2
                assert link.streaming
            finally:
                await link.close()

    asyncio.run(main())


@BOTH
def test_speed_is_clamped_at_the_link(mock_fleet, settings, personality):
    async def main():
        capped = type(settings)(origin=settings.origin, max_speed_m_s=4.0, max_climb_m_s=0.5)
        with mock_fleet(personality) as f:
            link = open_link(url(f.ports[0]), capped)
            try:
                await airborne(link)
                await fly(link, 30.0, 30.0, 4.0)
                assert link.latest.speed_h_m_s == pytest.approx(4.0, abs=0.15)
                deadline = time.monotonic() + 2.0
                while time.monotonic() < deadline:
                    link.set_velocity_enu(0.0, 0.0, 10.0)
                    await asyncio.sleep(0.05)
                assert link.latest.velocity.up_m == pytest.approx(0.5, abs=0.05)
                with pytest.raises(ValueError, match="finite"):
                    link.set_velocity_enu(math.nan, 0.0, 0.0)
            finally:
                await link.close()

    asyncio.run(main())


@BOTH
def test_a_killed_controller_process_lets_the_autopilot_failsafe_act(mock_fleet, personality):
    script = Path(__file__).with_name("link_process.py")
    with mock_fleet(personality) as f:
        env = {**os.environ, "PYTHONPATH": str(REPO)}  # the code under test, not an install
        proc = subprocess.Popen(
            [sys.executable, str(script), url(f.ports[0])],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        try:
            line = read_line(proc, timeout_s=60.0)
            assert line == "streaming", proc.stderr.read() if proc.poll() is not None else line
            time.sleep(2.0)
            vehicle = lambda: f.server.fleet.vehicles[0].ap  # noqa: E731
            speed = lambda: math.hypot(*vehicle().kin.vel[:2])  # noqa: E731
            assert f.call(speed) > 1.5
            # the link set the autopilot's failsafe at connect (ensure_failsafe)
            param = lambda name: f.call(lambda: vehicle().params.get(name))  # noqa: E731
            proc.kill()
            proc.wait(timeout=10)
            killed = time.monotonic()
            if personality is Personality.ARDUCOPTER:  # GUIDED velocity timeout: stop
                assert param("GUID_TIMEOUT") == pytest.approx(0.4)
                while f.call(speed) > 0.2:
                    assert time.monotonic() - killed < 0.5 + 3.0
                    time.sleep(0.1)
                assert time.monotonic() - killed > 0.4
            else:  # PX4: offboard loss after COM_OF_LOSS_T: Hold (COM_OBL_RC_ACT 5)
                assert param("COM_OF_LOSS_T") == pytest.approx(0.5)
                assert param("COM_OBL_RC_ACT") == 5
                hold = f.call(lambda: vehicle().rules.mode_name(vehicle().custom_mode))
                while "LOITER" not in hold:
                    assert time.monotonic() - killed < 0.5 + 3.0
                    time.sleep(0.1)
                    hold = f.call(lambda: vehicle().rules.mode_name(vehicle().custom_mode))
                assert f.call(lambda: vehicle().failsafe) == "offboard signal lost"
        finally:
            proc.kill()
            proc.wait(timeout=10)


def test_no_heartbeat_is_reported_within_its_deadline(settings):
    async def main():
        silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # listens, never answers
        silent.bind(("127.0.0.1", 0))
        try:
            link = open_link(url(silent.getsockname()[1]), settings)
            started = time.monotonic()
            with pytest.raises(NoHeartbeat, match=r"no autopilot heartbeat within 1\.5 s"):
                await link.connect(1.5)
            assert 1.4 < time.monotonic() - started < 1.5 + 2.0
            await link.close()
        finally:
            silent.close()

    asyncio.run(main())


@BOTH
def test_denied_arm_timeout_and_link_loss_are_typed(mock_fleet, settings, personality):
    async def main():
        quick = type(settings)(
            origin=settings.origin, command_timeout_s=1.5, heartbeat_timeout_s=2.0
        )
        with mock_fleet(personality) as f:
            link = open_link(url(f.ports[0]), quick)
            try:
                await link.connect(10)
                await link.wait_ready(30)
                f.call(f.server.faults.gps_loss, 0)
                with pytest.raises(CommandDenied) as refused:
                    await link.arm()
                # both take the mode (ArduCopter: GUIDED while disarmed, whatever the
                # position) and refuse the arm; the refusal carries the autopilot's words
                assert refused.value.command == "COMPONENT_ARM_DISARM"
                assert refused.value.result in ("FAILED", "TEMPORARILY_REJECTED")
                reason = {
                    Personality.ARDUCOPTER: "Arm: Need Position Estimate",
                    Personality.PX4: "Arming denied: no position estimate",
                }[personality]
                assert str(refused.value).endswith(f"({reason})")
                assert not link.armed
                f.call(f.server.faults.gps_restore, 0)
                await link.wait_ready(30)
                f.call(f.server.faults.kill, 0)  # silent from now on
                started = time.monotonic()
                with pytest.raises(CommandTimeout, match=r"no answer within 1\.5 s"):
                    await link.arm()
                assert 1.4 < time.monotonic() - started < 1.5 + 2.0
                await asyncio.sleep(2.5)
                assert not link.healthy
                with pytest.raises(LinkLost):
                    await link.land()
            finally:
                await link.close()

    asyncio.run(main())


@BOTH
def test_hold_land_and_rtl(mock_fleet, settings, personality):
    async def main():
        with mock_fleet(personality) as f:
            link = open_link(url(f.ports[0]), settings)
            try:
                await airborne(link)
                await fly(link, 3.0, 3.0, 3.0)
                await link.hold()
                assert not link.streaming
                await asyncio.sleep(2.0)  # brakes and holds where it is
                assert link.latest.mode is FlightMode.HOLD and link.latest.speed_h_m_s < 0.2
                with pytest.raises(CommandDenied, match="COMPONENT_ARM_DISARM refused"):
                    await link.disarm()  # in the air
                await link.land()
                deadline = time.monotonic() + 30
                while link.latest.armed:  # touches down, then disarms by itself
                    assert time.monotonic() < deadline, link.latest
                    await asyncio.sleep(0.2)
                assert link.latest.altitude_rel_m < 0.2
                landed_at = link.latest.position
                assert math.hypot(landed_at.east_m, landed_at.north_m) > 5.0  # where it was
                await link.arm()
                await link.takeoff(2.0)
                await link.rtl()
                await asyncio.sleep(4.0)
                t = link.latest
                assert t.mode is FlightMode.RTL
                homeward = math.hypot(t.position.east_m, t.position.north_m)
                climbing = t.altitude_rel_m > 2.5  # both autopilots climb to an RTL altitude
                assert climbing or homeward < math.hypot(landed_at.east_m, landed_at.north_m) - 1
            finally:
                await link.close()

    asyncio.run(main())


@BOTH
def test_not_ready_names_what_is_missing_and_disarm_on_the_ground(
    mock_fleet, settings, personality
):
    async def main():
        with mock_fleet(personality) as f:
            link = open_link(url(f.ports[0]), settings)
            try:
                await link.connect(10)
                f.call(f.server.faults.gps_loss, 0)
                await asyncio.sleep(1.0)  # the fix goes away in the next GPS_RAW_INT
                with pytest.raises(NotReady, match="3D GPS fix"):
                    await link.wait_ready(1.5)
                f.call(f.server.faults.gps_restore, 0)
                await link.wait_ready(30)
                await link.arm()
                await link.disarm()  # on the ground: allowed
                await asyncio.sleep(0.3)
                assert not link.latest.armed and not link.streaming
            finally:
                await link.close()

    asyncio.run(main())


PILOT_MODE = {Personality.ARDUCOPTER: 5, Personality.PX4: 3 << 16}  # LOITER / POSCTL


@BOTH
def test_a_pilot_taking_over_ends_velocity_control(mock_fleet, settings, personality):
    async def main():
        with mock_fleet(personality) as f:
            link = open_link(url(f.ports[0]), settings)
            try:
                await airborne(link)
                await fly(link, 3.0, 0.0, 2.0)
                ap = f.server.fleet.vehicles[0].ap
                f.call(lambda: ap.set_mode(PILOT_MODE[personality], time.monotonic()))
                await until_true(lambda: not link.streaming, 3.0)  # we let go at once
                await fly(link, 3.0, 0.0, 1.0)  # the controller keeps talking: ignored
                assert not link.streaming
                assert f.call(lambda: ap.custom_mode) == PILOT_MODE[personality]
                with pytest.raises(CommandDenied, match="already in the air"):
                    await link.takeoff(5.0)
                await link.set_guided()  # taking control back is explicit
                assert link.streaming
            finally:
                await link.close()

    asyncio.run(main())


def test_close_during_an_operation_ends_it_with_link_lost(mock_fleet, settings):
    async def main():
        with mock_fleet(Personality.PX4) as f:
            link = open_link(url(f.ports[0]), settings)
            await link.connect(10)
            await link.wait_ready(30)
            await link.arm()
            takeoff = asyncio.create_task(link.takeoff(5.0))
            await asyncio.sleep(0.5)
            await link.close()
            with pytest.raises(LinkLost):
                await asyncio.wait_for(takeoff, 2.0)

    asyncio.run(main())


async def until_true(condition, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline
        await asyncio.sleep(0.05)


@BOTH
@pytest.mark.parametrize("stop", [False, True])
def test_unused_streams_are_stopped_only_when_asked(mock_fleet, settings, personality, stop):
    """``link.stop_unused_streams``: the autopilot stops ATTITUDE, LOCAL_POSITION_NED and
    VFR_HUD on this link (the agent never reads them) and sets them back when it closes; by
    default they keep flowing, for a ground station that may share the port."""
    import msgspec
    from pymavlink import mavutil

    unused = ("ATTITUDE", "LOCAL_POSITION_NED", "VFR_HUD")
    ids = [getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{name}") for name in unused]

    async def main():
        with mock_fleet(personality) as f:
            link = open_link(url(f.ports[0]), msgspec.structs.replace(
                settings, stop_unused_streams=stop))  # fmt: skip
            try:
                await link.connect(10)
                await link.wait_ready(30)
                read = lambda: f.call(  # noqa: E731
                    lambda: [f.server.fleet.vehicles[0].schedule.interval_us(m) for m in ids]
                )
                deadline = time.monotonic() + (5.0 if stop else 1.5)  # requests run behind
                while time.monotonic() < deadline and not (stop and set(read()) == {-1}):
                    await asyncio.sleep(0.1)
                intervals = read()
                assert link.latest is not None  # the telemetry the agent reads still flows
            finally:
                await link.close()
            deadline = time.monotonic() + 3.0  # closed: back at the defaults for others
            while time.monotonic() < deadline and min(read()) <= 0:
                await asyncio.sleep(0.05)
            after = read()
        assert all(iv == -1 for iv in intervals) if stop else all(iv > 0 for iv in intervals), (
            intervals
        )
        assert all(iv > 0 for iv in after), after

    asyncio.run(main())
