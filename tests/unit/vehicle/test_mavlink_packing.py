"""MAVLink numbers and the command protocol, without sockets."""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from swarmctl.vehicle.autopilots import ardupilot, px4
from swarmctl.vehicle.mavlink_commands import CommandSender, Waiters
from swarmctl.vehicle.pymavlink_link import COMPONENT, VELOCITY_ONLY
from swarmctl.vehicle.types import CommandDenied, CommandTimeout, FlightMode, LinkLost
from tests import virtual_time


def test_velocity_only_type_mask_and_our_component():
    assert VELOCITY_ONLY == 0b0000_1101_1100_0111 == 3527  # vx, vy, vz used; rest ignored
    assert COMPONENT == 191


def test_px4_custom_mode_packing_and_decoding():
    assert px4.px4_custom_mode(6) == 0x0006_0000  # OFFBOARD
    assert px4.px4_custom_mode(4, 3) == 0x0304_0000  # AUTO.LOITER
    table = {
        0x0006_0000: FlightMode.GUIDED,
        0x0304_0000: FlightMode.HOLD,
        0x0204_0000: FlightMode.TAKEOFF,
        0x0504_0000: FlightMode.RTL,
        0x0604_0000: FlightMode.LAND,
        0x0003_0000: FlightMode.MANUAL,
        0x0099_0000: FlightMode.OTHER,
    }
    for custom, mode in table.items():
        assert px4.PROFILE.decode_mode(custom) is mode
    assert px4.PROFILE.set_mode_params(0x0304_0000) == (1.0, 4.0, 3.0)


def test_arducopter_mode_numbers():
    table = {
        4: FlightMode.GUIDED,
        17: FlightMode.HOLD,
        5: FlightMode.HOLD,
        6: FlightMode.RTL,
        27: FlightMode.RTL,
        9: FlightMode.LAND,
        0: FlightMode.MANUAL,
        99: FlightMode.OTHER,
    }
    for custom, mode in table.items():
        assert ardupilot.PROFILE.decode_mode(custom) is mode
    assert ardupilot.PROFILE.request(FlightMode.HOLD) == 17  # BRAKE
    assert ardupilot.PROFILE.set_mode_params(4) == (1.0, 4.0, 0.0)


def ack(command, result, target_system=1, target_component=191):
    return M.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)


def test_command_sender_takes_only_acks_for_us_and_retries():
    async def main():
        sent = []
        sender = CommandSender(lambda c, conf, p: sent.append((c, conf)), lambda: loop.time())
        loop = asyncio.get_running_loop()
        run = asyncio.create_task(sender.run(M.MAV_CMD_COMPONENT_ARM_DISARM, (1,), 3.0))
        await asyncio.sleep(0.6)  # one retry by now
        assert [s[1] for s in sent] == [0, 1]  # confirmation counts up
        for foreign in (ack(400, 0, target_system=255), ack(400, 0, target_component=190)):
            sender.on_ack(foreign, 1, 191)  # a ground station's ACK: not ours
        await asyncio.sleep(0)
        assert not run.done()
        sender.on_ack(ack(400, M.MAV_RESULT_IN_PROGRESS), 1, 191)
        await asyncio.sleep(0.6)
        assert len(sent) == 2  # working on it: not sent again
        sender.on_ack(ack(400, M.MAV_RESULT_DENIED), 1, 191)
        with pytest.raises(CommandDenied, match="COMPONENT_ARM_DISARM refused: DENIED"):
            await run

    virtual_time.run(main())


def test_command_sender_deadline_and_close():
    async def main():
        loop = asyncio.get_running_loop()
        sender = CommandSender(lambda *a: None, loop.time)
        started = loop.time()
        with pytest.raises(CommandTimeout, match=r"no answer within 0\.3 s"):
            await sender.run(M.MAV_CMD_NAV_LAND, (), 0.3)
        assert loop.time() - started < 0.6
        pending = asyncio.create_task(sender.run(M.MAV_CMD_NAV_LAND, (), 5.0))
        await asyncio.sleep(0.05)
        sender.close()
        with pytest.raises(LinkLost):
            await pending
        waiters = Waiters()
        wait = asyncio.create_task(waiters.until(lambda: False, 5.0, "never"))
        await asyncio.sleep(0)
        waiters.close()
        with pytest.raises(LinkLost):
            await wait

    virtual_time.run(main())
