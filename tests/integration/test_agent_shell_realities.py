"""Take-off against an autopilot that refuses to arm for a while (ArduCopter's EKF still
settling), auto_takeoff, and how a reconnected agent reads the vehicle's mode."""

from __future__ import annotations

import asyncio
import logging

import pytest

from swarmctl.agent.runtime import Phase
from swarmctl.gossip.messages import Action
from swarmctl.vehicle.types import FlightMode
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


def test_only_the_hold_its_own_stall_caused_is_taken_back(caplog):
    """PX4 (a fake with its offboard-loss Hold): the Hold that follows this agent's own
    setpoint silence is taken back at once; the same Hold while the setpoints flowed (a
    geofence breach, say) is the autopilot's: hands off, the autopilot's word on the bus,
    until an operator's resume. A pilot's mode change: test_agent_shell."""
    caplog.set_level(logging.INFO, logger="swarmctl.agent.runtime")

    async def main() -> None:
        async with flying(config_with(), {0: "fake:home=300,300&px4=1"}) as fleet:
            agent, link = fleet.agents[0], fleet.link(0)
            await take_off(fleet, 0)
            link.take_over(FlightMode.HOLD, failsafe=True, notice="Failsafe: offboard signal lost",
                           silence_s=0.8)  # fmt: skip
            await until(lambda: link.mode is FlightMode.GUIDED, why="taken back")
            await until(lambda: agent.phase is Phase.MONITORING, why="monitoring again")
            said = [r.event for r in caplog.records if hasattr(r, "event")]
            assert "the autopilot held after this agent's silence: taking it back" in said
            assert "hands off until an operator's command" not in said

            await asyncio.sleep(1.2)  # a second after its own last change
            link.take_over(FlightMode.HOLD, failsafe=True, notice="Geofence violated",
                           silence_s=0.1)  # fmt: skip
            state = await until(lambda: (s := fleet.state(0)) and s.phase == "autopilot_failsafe"
                                and s, why="hands off")  # fmt: skip
            assert state.why == "Geofence violated"
            await asyncio.sleep(2.0)
            assert link.mode is FlightMode.HOLD and agent.phase is Phase.AUTOPILOT_FAILSAFE
            assert (await fleet.send(0, Action.RESUME)).ok  # the operator takes it back
            await until(lambda: agent.phase is Phase.MONITORING, why="resumed")
            assert link.mode is FlightMode.GUIDED
            # the cleared reason reaches the station with the next state beacon
            await until(lambda: (s := fleet.state(0)) and s.why == "", why="reason cleared")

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
            assert "hands off until an operator's command" not in said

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
