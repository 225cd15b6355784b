"""Take-off against an autopilot that refuses to arm for a while (ArduCopter's EKF still
settling), auto_takeoff, and how a reconnected agent reads the vehicle's mode."""

from __future__ import annotations

import asyncio
import logging

import pytest

from swarmctl.agent.decide import chosen_by_failsafe, vehicle_phase
from swarmctl.agent.runtime import Phase
from swarmctl.geo import Enu
from swarmctl.gossip.messages import Action
from swarmctl.vehicle.types import FlightMode, LandedState, Telemetry
from tests.integration.test_agent_shell import config_with, flying, take_off, until

pytestmark = pytest.mark.timeout(30)


def test_takeoff_retries_a_refused_arm_and_says_why(caplog):
    caplog.set_level(logging.INFO, logger="swarmctl.agent.runtime")
    config = config_with(agent__reconnect_s=0.2, agent__arm_timeout_s=5.0)

    async def main() -> None:
        async with flying(config, {0: "fake:home=300,300&arm_refusals=3"}) as fleet:
            agent = fleet.agents[0]
            await until(lambda: agent.phase is Phase.ON_GROUND)
            ack = await fleet.send(0, Action.TAKEOFF)
            assert ack.ok, ack  # refused three times, armed on the fourth
            await until(lambda: agent.phase is Phase.MONITORING)
            assert fleet.link(0).arm_refusals == 0 and agent.took_off
            retries = [r for r in caplog.records if getattr(r, "event", "").startswith("arming")]
            assert retries and "Need Position Estimate" in retries[0].fields["reason"]

    asyncio.run(main())


def test_a_takeoff_refused_past_its_deadline_answers_the_reason():
    config = config_with(agent__reconnect_s=0.2, agent__arm_timeout_s=0.5)

    async def main() -> None:
        async with flying(config, {0: "fake:home=300,300&arm_refusals=100"}) as fleet:
            agent = fleet.agents[0]
            await until(lambda: agent.phase is Phase.ON_GROUND)
            ack = await fleet.send(0, Action.TAKEOFF)
            assert not ack.ok and "arming refused for 0.5 s" in ack.reason, ack
            assert "Need Position Estimate" in ack.reason
            assert agent.phase is Phase.ON_GROUND and not agent.took_off

    asyncio.run(main())


def test_auto_takeoff_takes_off_once_the_vehicle_arms_however_long_it_takes():
    """auto_takeoff (docs/real_drones.md, "Ready") against an autopilot that refuses every
    arm for longer than one takeoff's arm deadline: the agent keeps trying until it flies."""
    config = config_with(
        agent__auto_takeoff=True, agent__reconnect_s=0.2, agent__arm_timeout_s=0.5
    )

    async def main() -> None:
        async with flying(config, {0: "fake:home=300,300&arm_refusals=8"}) as fleet:
            agent = fleet.agents[0]
            await until(lambda: agent.phase is Phase.MONITORING, timeout_s=20)
            assert agent.took_off and fleet.link(0).arm_refusals == 0

    asyncio.run(main())


def telemetry(mode: FlightMode, *, failsafe=False, rc_link=None, up=20.0) -> Telemetry:
    landed = LandedState.IN_AIR if up > 1 else LandedState.ON_GROUND
    return Telemetry(
        0.0, Enu(0.0, 0.0, up), up, Enu(0.0, 0.0, 0.0), 0.0, True, mode, landed,
        1.0, 16.0, 3, 12, failsafe=failsafe, rc_link=rc_link,
    )  # fmt: skip


def test_a_reconnected_agent_tells_a_failsafe_mode_from_a_pilot():
    # PX4's offboard-loss Position mode with no RC (it sinks): the failsafe's, take it back
    assert chosen_by_failsafe(telemetry(FlightMode.MANUAL, rc_link=False))
    assert vehicle_phase(telemetry(FlightMode.MANUAL, rc_link=False)) is None
    # flagged by the autopilot (PX4: system status CRITICAL): also the failsafe's
    assert vehicle_phase(telemetry(FlightMode.MANUAL, failsafe=True, rc_link=True)) is None
    # a transmitter is heard, or nobody can tell: a pilot's, hands off
    assert vehicle_phase(telemetry(FlightMode.MANUAL, rc_link=True)) is Phase.PILOT
    assert vehicle_phase(telemetry(FlightMode.MANUAL)) is Phase.PILOT
    # an RTL or landing stays the autopilot's, failsafe or not; holds and GUIDED rejoin
    assert vehicle_phase(telemetry(FlightMode.RTL, failsafe=True)) is Phase.RETURNING
    assert vehicle_phase(telemetry(FlightMode.LAND, rc_link=False)) is Phase.LANDING
    assert vehicle_phase(telemetry(FlightMode.HOLD)) is None
    assert vehicle_phase(telemetry(FlightMode.GUIDED)) is None
    assert vehicle_phase(telemetry(FlightMode.MANUAL, rc_link=False, up=0.0)) is Phase.ON_GROUND


def test_a_failsafe_that_takes_the_vehicle_from_a_live_agent_is_undone(caplog):
    """The autopilot's own failsafe (the agent stalled: offboard loss) put the drone in a
    hold or a stick mode with no transmitter: the agent takes it back. A pilot's mode
    change (a transmitter heard) is left alone (test_agent_shell)."""
    caplog.set_level(logging.INFO, logger="swarmctl.agent.runtime")

    async def main() -> None:
        async with flying(config_with(), {0: "fake:home=300,300"}) as fleet:
            agent, link = fleet.agents[0], fleet.link(0)
            await take_off(fleet, 0)
            link.failsafe, link.rc_link, link.mode = True, False, FlightMode.MANUAL
            await until(lambda: link.mode is FlightMode.GUIDED, why="taken back")
            await until(lambda: agent.phase is Phase.MONITORING, why="monitoring again")
            said = [r.event for r in caplog.records if hasattr(r, "event")]
            assert "autopilot failsafe took the vehicle: taking it back" in said
            assert "control lost: hands off until resume" not in said

    asyncio.run(main())


def test_a_px4_landing_is_not_taken_for_a_pilot(caplog):
    """PX4 returns to OFFBOARD on disarm after a landing: that is on_ground, not a pilot
    taking over (a false "control lost" was logged at every landing)."""
    caplog.set_level(logging.INFO, logger="swarmctl.agent.runtime")

    async def main() -> None:
        async with flying(config_with(), {0: "fake:home=300,300&px4=1"}) as fleet:
            agent, link = fleet.agents[0], fleet.link(0)
            await take_off(fleet, 0)
            assert (await fleet.send(0, Action.LAND)).ok
            await until(lambda: agent.phase is Phase.ON_GROUND, why="landed")
            await asyncio.sleep(1.0)
            assert agent.phase is Phase.ON_GROUND and link.mode is FlightMode.GUIDED
            said = [r.event for r in caplog.records if hasattr(r, "event")]
            assert "control lost: hands off until resume" not in said

    asyncio.run(main())


def test_an_autopilot_failsafe_not_as_needed_is_said_loudly_and_no_take_off(caplog):
    caplog.set_level(logging.INFO, logger="swarmctl.agent.runtime")

    async def main() -> None:
        async with flying(config_with(), {0: "fake:home=300,300&failsafe=unset"}) as fleet:
            await until(lambda: fleet.agents[0].phase is Phase.ON_GROUND)
            ack = await fleet.send(0, Action.TAKEOFF)
            assert not ack.ok and "take-off refused: autopilot failsafe not as needed" in ack.reason
            assert "GUID_TIMEOUT is 3, wanted 0.4" in ack.reason, ack
            assert fleet.agents[0].phase is Phase.ON_GROUND and not fleet.link(0).armed

    asyncio.run(main())
    loud = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert loud and "NOT as this agent needs it" in loud[0].getMessage()
    assert "GUID_TIMEOUT is 3, wanted 0.4" in loud[0].getMessage()


def test_ignore_takes_off_without_the_autopilot_failsafe_and_says_so(caplog):
    caplog.set_level(logging.INFO, logger="swarmctl.agent.runtime")
    config = config_with(link__autopilot_failsafe="ignore")

    async def main() -> None:
        async with flying(config, {0: "fake:home=300,300&failsafe=unset"}) as fleet:
            await until(lambda: fleet.agents[0].phase is Phase.ON_GROUND)
            ack = await fleet.send(0, Action.TAKEOFF)
            assert ack.ok, ack
            await until(lambda: fleet.agents[0].phase is Phase.MONITORING)

    asyncio.run(main())
    said = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("taking off WITHOUT the autopilot's own failsafe" in m for m in said), said
