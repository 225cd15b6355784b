"""Readiness, re-arming and the autopilot failsafe parameters, both adapters, against
sitl_mock taught what the real autopilots do (tests/sitl flies the real ones):
ArduCopter's EKF settling long after its GPS fix, PX4 back in OFFBOARD after a landing,
and the offboard/guided timeouts the agent sets at connect."""

from __future__ import annotations

import asyncio
import time

import pytest

from sitl_mock.modes import Personality
from swarmctl.vehicle.link import open_link
from swarmctl.vehicle.settings import LinkSettings
from swarmctl.vehicle.types import CommandDenied, FlightMode, NotReady

from .conftest import ORIGIN

pytestmark = pytest.mark.timeout(120)
SETTINGS = LinkSettings(origin=ORIGIN, command_timeout_s=5.0)


def pymavlink(port: int) -> str:
    return f"udpout:127.0.0.1:{port}"


def mavsdk(port: int) -> str:
    return f"mavsdk:udpout://127.0.0.1:{port}"


def test_a_link_keeps_its_dialect_whatever_switched_the_process_one(mock_fleet):
    """mavutil keeps one dialect for the whole process: a connection made with another
    (``common``, as a tool or a test harness may) must not make ArduCopter's
    EKF_STATUS_REPORT unknown to the vehicle links opened after it."""
    from pymavlink import mavutil

    before = (mavutil.mavlink, mavutil.current_dialect)

    async def main() -> None:
        with mock_fleet(Personality.ARDUCOPTER) as f:
            other = mavutil.mavlink_connection(pymavlink(f.ports[0]), dialect="common")
            other.close()
            assert mavutil.current_dialect == "common"
            link = open_link(pymavlink(f.ports[0]), SETTINGS)
            try:
                await link.connect(10)
                await link.wait_ready(10.0)  # the EKF's report heard: it is ready
                assert link.position_estimate
            finally:
                await link.close()

    try:
        asyncio.run(main())
    finally:
        mavutil.mavlink, mavutil.current_dialect = before


def test_arducopter_is_ready_only_once_its_ekf_uses_gps(mock_fleet):
    """GPS fix, home and the (STABILIZE) pre-arm bit come at once; the link waits for the
    EKF's absolute position, naming it, and an early arm is refused with ArduCopter's
    own reason."""

    async def main() -> None:
        with mock_fleet(Personality.ARDUCOPTER, ekf_settle_s=6.0) as f:
            link = open_link(pymavlink(f.ports[0]), SETTINGS)
            try:
                await link.connect(10)
                with pytest.raises(NotReady, match=r"position estimate \(EKF not using GPS"):
                    await link.wait_ready(2.0)
                with pytest.raises(CommandDenied, match="Arm: Need Position Estimate"):
                    await link.arm()
                assert link.mode is FlightMode.GUIDED  # taken while disarmed, as ArduCopter
                started = time.monotonic()
                await link.wait_ready(20.0)
                settled = f.call(lambda: f.server.fleet.vehicles[0].ap.ekf_ready_at)
                assert time.monotonic() - started < 10.0 and settled > 0
                await link.arm()
                assert link.armed
            finally:
                await link.close()

    asyncio.run(main())


@pytest.mark.parametrize("adapter", [pymavlink, mavsdk], ids=["pymavlink", "mavsdk"])
def test_px4_arms_again_after_a_landing(mock_fleet, adapter):
    """PX4 is back in OFFBOARD, disarmed, with no setpoints after a landing: not armable
    there. wait_ready puts it in Hold, and it takes off again."""

    async def main() -> None:
        with mock_fleet(Personality.PX4) as f:
            link = open_link(adapter(f.ports[0]), SETTINGS)
            try:
                await link.connect(10)
                for flight in range(2):
                    await link.wait_ready(20.0)
                    await link.arm()
                    await link.takeoff(3.0)
                    await link.set_guided()
                    await link.land()
                    deadline = time.monotonic() + 30
                    while link.latest is None or link.latest.armed:
                        assert time.monotonic() < deadline, "landed and disarmed"
                        await asyncio.sleep(0.2)
                    await asyncio.sleep(1.5)
                    mode = f.call(lambda: f.server.fleet.vehicles[0].ap.rules.mode_name(
                        f.server.fleet.vehicles[0].ap.custom_mode))  # fmt: skip
                    assert mode == "OFFBOARD", f"flight {flight}: {mode}"
            finally:
                await link.close()

    asyncio.run(main())


PX4_FAILSAFE = {
    "COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 5, "MPC_ACC_HOR": 5.0, "MPC_JERK_AUTO": 30.0
}  # fmt: skip


@pytest.mark.parametrize(
    ("personality", "adapter", "wanted"),
    [
        (Personality.ARDUCOPTER, pymavlink, {"GUID_TIMEOUT": 0.4}),
        (Personality.PX4, pymavlink, PX4_FAILSAFE),
        (Personality.PX4, mavsdk, PX4_FAILSAFE),
    ],
    ids=["arducopter-pymavlink", "px4-pymavlink", "px4-mavsdk"],
)
def test_the_autopilot_failsafe_is_set_or_verified(mock_fleet, personality, adapter, wanted):
    async def main() -> None:
        with mock_fleet(personality) as f:
            param = lambda name: f.call(lambda: f.server.fleet.vehicles[0].ap.params.get(name))  # noqa: E731
            before = {name: param(name) for name in wanted}
            link = open_link(adapter(f.ports[0]), SETTINGS)
            try:
                await link.connect(10)
                checks = await link.ensure_failsafe(apply=False)  # verify: read only
                assert {c.param for c in checks} == set(wanted)
                assert not any(c.ok for c in checks) and not any(c.applied for c in checks)
                assert {c.param: c.found for c in checks} == before
                assert {name: param(name) for name in wanted} == before  # untouched
                checks = await link.ensure_failsafe(apply=True)
                assert all(c.ok and c.applied for c in checks), [c.describe() for c in checks]
                assert {name: param(name) for name in wanted} == pytest.approx(wanted)
                again = await link.ensure_failsafe(apply=True)  # already so: nothing written
                assert all(c.ok and not c.applied for c in again)
            finally:
                await link.close()

    asyncio.run(main())


def test_mavsdk_speaks_as_the_vehicle_it_found(mock_fleet):
    """No vehicle_sysid given: MAVSDK (whose id is fixed at creation) learns the
    vehicle's id and connects again as it."""

    async def main() -> None:
        with mock_fleet(Personality.PX4, count=2) as f:
            link = open_link(mavsdk(f.ports[1]), SETTINGS)
            try:
                await link.connect(15)
                assert link.system_id == 2 and link.own_ids == (2, 191)
                await link.wait_ready(20.0)
                await link.arm()  # commands from its new identity are heard
                assert link.latest is not None
            finally:
                await link.close()

    asyncio.run(main())
