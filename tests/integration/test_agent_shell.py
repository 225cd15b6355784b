"""The agent's shell (swarmctl.agent.runtime: its loops, operations and links around the
pure ``decide``, which tests/unit/agent/test_decide.py covers on a virtual clock) on fake
vehicles, over an in-memory gossip bus, in real time.

Each test runs real agents (``launch.run_agent``: gossip, then the agent's loops) on a
``FakeLink`` that moves in real time, plus a ground node that watches the bus and sends
signed commands. Timeouts are shortened; timing assertions are only lower bounds or
generous deadlines, since other real-time tests may share the two cores.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

import pytest

from swarmctl.agent.launch import link_settings, run_agent
from swarmctl.agent.runtime import Agent, Phase
from swarmctl.config import Config, load_config
from swarmctl.gossip.messages import Ack, Action, Command, Flag, NodeState, Role
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import FleetKey
from swarmctl.gossip.transport import MemoryBus, MemoryTransport
from swarmctl.vehicle.fake import FakeLink
from swarmctl.vehicle.link import open_link
from swarmctl.vehicle.types import FlightMode
from tests.keys import DRONES, GCS

pytestmark = pytest.mark.timeout(30)
KEY = FleetKey(b"x" * 32)
FAST = {
    "agent.altitude_m": 2,
    "agent.layer_step_m": 0.5,
    "agent.isolation_timeout_s": 30,  # tests of isolation shorten it
    "agent.rtl_timeout_s": 1,
    "agent.root_timeout_s": 1,
    "agent.leave_announce_s": 0.3,
    "gossip.command_timeout_s": 2,
}
BASE = load_config("configs/live.yaml").with_overrides(FAST)
_ids = itertools.count()
ELECTION = "root lost: election"


def config_with(**overrides: Any) -> Config:
    return BASE.with_overrides({k.replace("__", "."): v for k, v in overrides.items()})


@dataclass
class Fleet:
    ground: GossipNode  # hears everything, sends the commands
    agents: dict[int, Agent]
    tasks: list[asyncio.Task[None]] = field(default_factory=list)
    bus: MemoryBus = field(default_factory=MemoryBus)  # what they all hear each other on

    def link(self, node: int) -> FakeLink:
        link = self.agents[node].link
        assert isinstance(link, FakeLink)
        return link

    def state(self, node: int) -> NodeState | None:
        return next((s for s in self.ground.neighbours() if s.id == node), None)

    async def send(self, target: int, action: Action, cmd_id: str | None = None, **kw) -> Ack:
        cmd_id = cmd_id or f"cmd-{next(_ids)}"
        return await self.ground.command(Command(cmd_id, target, action, time.time(), **kw))

    def check_running(self) -> None:
        for task in self.tasks:
            if task.done():  # an agent must never end on its own
                raise AssertionError(f"{task.get_name()} ended") from task.exception()


@contextlib.asynccontextmanager
async def flying(config: Config, vehicles: dict[int, str]) -> AsyncIterator[Fleet]:
    """Agents ``{id: fake url}`` and a ground node on one bus; all stopped on the way out."""
    assert config.fleet is not None
    bus = MemoryBus()
    ground = GossipNode(MemoryTransport(bus), config.gossip, KEY, node_id=None, commands=GCS)
    await ground.start()
    agents = {}
    for node, url in vehicles.items():
        link = open_link(url, link_settings(config))
        gossip = GossipNode(MemoryTransport(bus), config.gossip, KEY, node,
                            fleet_size=config.fleet.size, commands=DRONES)  # fmt: skip
        agents[node] = Agent(node, link, gossip, config)
    fleet = Fleet(ground, agents, bus=bus)
    fleet.tasks = [asyncio.create_task(run_agent(a), name=f"agent {n}") for n, a in agents.items()]
    try:
        yield fleet
        fleet.check_running()
    finally:
        for task in fleet.tasks:
            task.cancel()
        await asyncio.gather(*fleet.tasks, return_exceptions=True)
        await ground.close()


async def until(what: Callable[[], object], timeout_s: float = 8.0, why: str = "") -> Any:
    """Poll ``what`` until it is truthy; its value."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = what()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {why or what}")
        await asyncio.sleep(0.02)


def flags_of(fleet: Fleet, node: int) -> Flag | None:
    s = fleet.state(node)
    return None if s is None else Flag(s.flags)


class PhaseLog:
    """The agents' phase changes, as they log them (node, new phase, time)."""

    def __init__(self, caplog: pytest.LogCaptureFixture) -> None:
        caplog.set_level(logging.INFO, logger="swarmctl.agent.runtime")
        self._caplog = caplog

    def of(self, node: int) -> list[tuple[str, float]]:
        return [
            (r.fields["new"], r.created)
            for r in self._caplog.records
            if getattr(r, "event", None) == "phase" and r.node == node
        ]

    def phases(self, node: int) -> list[str]:
        return [p for p, _ in self.of(node)]

    def first(self, node: int, phase: Phase) -> float:
        return next(t for p, t in self.of(node) if p == phase.value)


async def take_off(fleet: Fleet, *nodes: int) -> None:
    for node in nodes:
        await until(lambda n=node: fleet.agents[n].phase is Phase.ON_GROUND, why="on the ground")
    acks = await asyncio.gather(*(fleet.send(n, Action.TAKEOFF) for n in nodes))
    assert all(a.ok for a in acks), acks
    for node in nodes:
        await until(lambda n=node: fleet.agents[n].phase is Phase.MONITORING, why="monitoring")


def test_takeoff_and_flight_commands(caplog):
    log = PhaseLog(caplog)

    async def main() -> None:
        async with flying(BASE, {0: "fake:home=300,300"}) as fleet:
            agent = fleet.agents[0]
            await until(lambda: agent.phase is Phase.ON_GROUND)
            s = await until(lambda: fleet.state(0), why="its state on the bus")
            assert Flag.ON_GROUND in Flag(s.flags) and s.phase == "on_ground"
            assert s.role is Role.ROOT and s.channel == 0 and s.id == 0
            assert 0 in fleet.ground.alive

            # on the ground: flight commands other than takeoff (and land) are refused
            for action in (Action.HOLD, Action.RESUME, Action.RTL):
                ack = await fleet.send(0, action)
                assert not ack.ok and "on the ground" in ack.reason, ack
            ack = await fleet.send(0, Action.LAND)
            assert ack.ok and "already on the ground" in ack.reason
            assert agent.phase is Phase.ON_GROUND and not fleet.link(0).armed

            first = await fleet.send(0, Action.TAKEOFF, "takeoff-1")
            assert first.ok and first.node == 0 and first.command_id == "takeoff-1", first
            await until(lambda: agent.phase is Phase.MONITORING)
            assert log.phases(0)[:4] == ["on_ground", "taking_off", "joining", "monitoring"]
            assert fleet.link(0).position.up_m >= 2.0 - BASE.link.altitude_tolerance_m
            # the same command id again: the first answer, not a new one
            assert await fleet.send(0, Action.TAKEOFF, "takeoff-1") == first
            again = await fleet.send(0, Action.TAKEOFF)
            assert again.ok and "already airborne" in again.reason, again
            await until(lambda: (f := flags_of(fleet, 0)) is not None and not f, why="no flags")

            ack = await fleet.send(0, Action.HOLD)
            assert ack.ok and agent.phase is Phase.HOLDING and agent.hold_reason == "command"
            assert fleet.link(0).mode is FlightMode.HOLD
            await until(lambda: Flag.HOLDING in (flags_of(fleet, 0) or Flag.NONE))
            ack = await fleet.send(0, Action.HOLD)
            assert ack.ok and "already holding" in ack.reason, ack

            ack = await fleet.send(0, Action.RESUME)
            assert ack.ok and agent.phase in (Phase.JOINING, Phase.MONITORING), ack
            assert fleet.link(0).mode is FlightMode.GUIDED
            await until(lambda: agent.phase is Phase.MONITORING)
            ack = await fleet.send(0, Action.RESUME)
            assert ack.ok and "already" in ack.reason

            ack = await fleet.send(0, Action.RTL)
            assert ack.ok and agent.phase is Phase.RETURNING, ack
            assert fleet.link(0).mode is FlightMode.RTL
            await until(lambda: Flag.LEAVING in (flags_of(fleet, 0) or Flag.NONE))
            ack = await fleet.send(0, Action.RTL)
            assert ack.ok and "already returning" in ack.reason

            ack = await fleet.send(0, Action.LAND)
            assert ack.ok and agent.phase is Phase.LANDING, ack
            await until(lambda: agent.phase is Phase.ON_GROUND, why="landed")
            assert fleet.link(0).position.up_m == 0.0
            s = await until(lambda: (s := fleet.state(0)) and s.phase == "on_ground" and s)
            assert Flag.ON_GROUND in Flag(s.flags)

    asyncio.run(main())


def test_relocate_and_channel_commands():
    async def main() -> None:
        vehicles = {0: "fake:home=300,300", 1: "fake:home=330,300"}
        async with flying(BASE, vehicles) as fleet:
            await take_off(fleet, 0, 1)  # 1 monitors once it has heard 0's beacon
            root, member = fleet.agents[0], fleet.agents[1]
            assert member.membership.root_id == 0 and not member.membership.is_root

            ack = await fleet.send(1, Action.RELOCATE, point=(350.0, 320.0))
            assert not ack.ok and "not the root of channel 0" in ack.reason, ack
            ack = await fleet.send(0, Action.RELOCATE)
            assert not ack.ok and "no point" in ack.reason, ack
            for outside in ((700.0, 300.0), (300.0, -5.0), (5.0, 300.0)):  # last: within R_circle
                ack = await fleet.send(0, Action.RELOCATE, point=outside)
                assert not ack.ok and "outside the geofence" in ack.reason, (outside, ack)
            assert fleet.ground.beacon(0).target is None

            ack = await fleet.send(0, Action.RELOCATE, point=(350.0, 320.0))
            assert ack.ok and "relocating channel 0" in ack.reason, ack
            b = await until(lambda: (b := fleet.ground.beacon(0)) and b.target and b)
            assert b.target == (350.0, 320.0) and b.root == 0 and b.epoch >= 2
            await until(lambda: member.membership.root_target == (350.0, 320.0))

            # set_channel to its own id: 1 founds channel 1 and beacons as its root
            ack = await fleet.send(1, Action.SET_CHANNEL, "chan-1", channel=1)
            assert ack.ok and ack.reason == "channel 1 as root", ack
            b = await until(lambda: fleet.ground.beacon(1), why="channel 1's beacon")
            assert b.root == 1 and b.channel == 1 and b.target is None
            s = await until(lambda: (s := fleet.state(1)) and s.channel == 1 and s)
            assert s.role is Role.ROOT
            epoch = member.membership.epoch
            assert await fleet.send(1, Action.SET_CHANNEL, "chan-1", channel=1) == ack
            ack = await fleet.send(1, Action.SET_CHANNEL, channel=1)  # new id, same state
            assert ack.ok and ack.reason == "already root of channel 1", ack
            assert member.membership.epoch == epoch
            ack = await fleet.send(1, Action.SET_CHANNEL)
            assert not ack.ok and "no channel" in ack.reason

            # and back: merging into channel 0 makes it a monitor of 0 again
            ack = await fleet.send(1, Action.MERGE_INTO, channel=0)
            assert ack.ok and ack.reason == "channel 0 as monitor", ack
            await until(lambda: member.membership.root_id == 0, why="following 0 again")
            s = await until(lambda: (s := fleet.state(1)) and s.channel == 0 and s)
            assert s.role is Role.MONITOR
            assert root.membership.is_root and root.phase is Phase.MONITORING
        # run_agent leaves airborne drones holding, and closes their links
        for node in (0, 1):
            assert fleet.link(node).mode is FlightMode.HOLD and not fleet.link(node).healthy

    asyncio.run(main())


def test_a_lone_monitor_holds_when_isolated_then_returns(caplog):
    log = PhaseLog(caplog)
    config = config_with(agent__isolation_timeout_s=1, agent__rtl_timeout_s=1)

    async def main() -> None:
        async with flying(config, {1: "fake:home=200,200"}) as fleet:  # its root 0 is absent
            agent = fleet.agents[1]
            await until(lambda: agent.phase is Phase.ON_GROUND)
            await asyncio.sleep(1.5)  # waiting on the ground longer than any timeout
            assert (await fleet.send(1, Action.TAKEOFF)).ok
            await until(lambda: agent.phase is Phase.HOLDING, why="holding")
            assert agent.hold_reason == "isolated"
            assert fleet.link(1).mode is FlightMode.HOLD
            await until(lambda: Flag.HOLDING in (flags_of(fleet, 1) or Flag.NONE))
            await until(lambda: agent.phase is Phase.RETURNING, why="returning")
            assert fleet.link(1).mode is FlightMode.RTL
            held, returned = log.first(1, Phase.HOLDING), log.first(1, Phase.RETURNING)
            flying_at = log.first(1, Phase.JOINING)
            assert held - flying_at >= 0.9 * config.agent.isolation_timeout_s
            # the root-loss grace (isolation_timeout_s) also runs from takeoff, not from
            # start: it may elect itself, but not the moment it is airborne
            elections = [r.created for r in caplog.records if getattr(r, "event", "") == ELECTION]
            assert all(t - flying_at >= 0.9 * config.agent.isolation_timeout_s for t in elections)
            assert returned - held >= 0.9 * config.agent.rtl_timeout_s
            ack = await fleet.send(1, Action.RTL)
            assert ack.ok and "already returning" in ack.reason

    asyncio.run(main())


def test_a_monitor_with_its_root_is_not_isolated():
    config = config_with(agent__isolation_timeout_s=1, agent__rtl_timeout_s=1)

    async def main() -> None:
        vehicles = {0: "fake:home=300,300", 1: "fake:home=330,300"}
        async with flying(config, vehicles) as fleet:
            await take_off(fleet, 0, 1)
            await asyncio.sleep(2.5)  # well past isolation_timeout_s
            assert fleet.agents[0].phase is Phase.MONITORING
            assert fleet.agents[1].phase is Phase.MONITORING
            assert fleet.agents[1].membership.root_id == 0
            assert fleet.agents[1].membership.elections == 0

    asyncio.run(main())


def test_pilot_takeover_means_hands_off():
    async def main() -> None:
        async with flying(BASE, {0: "fake:home=300,300"}) as fleet:
            await take_off(fleet, 0)
            agent, link = fleet.agents[0], fleet.link(0)
            calls: list[tuple[float, float, float]] = []
            original = link.set_velocity_enu

            def counting(east: float, north: float, up: float, accel=None) -> None:
                calls.append((east, north, up))
                original(east, north, up, accel)

            link.set_velocity_enu = counting  # type: ignore[method-assign]
            await until(lambda: len(calls) >= 3, why="setpoints while monitoring")
            link.mode = FlightMode.MANUAL  # the pilot flips the mode switch
            sent = len(calls)
            await until(lambda: agent.phase is Phase.PILOT, why="pilot phase")
            await until(lambda: Flag.LEAVING in (flags_of(fleet, 0) or Flag.NONE))
            await asyncio.sleep(1.0)
            assert len(calls) == sent  # not one setpoint after the takeover
            assert link.mode is FlightMode.MANUAL and agent.phase is Phase.PILOT
            # the operator hands control back
            ack = await fleet.send(0, Action.RESUME)
            assert ack.ok, ack
            await until(lambda: agent.phase is Phase.MONITORING)
            await until(lambda: len(calls) > sent, why="setpoints again")

    asyncio.run(main())


def test_vehicle_link_loss_withdraws_the_node_and_it_rejoins():
    async def main() -> None:
        vehicles = {0: "fake:home=300,300", 1: "fake:home=330,300"}
        async with flying(BASE, vehicles) as fleet:
            await take_off(fleet, 0, 1)
            agent, link = fleet.agents[1], fleet.link(1)
            await until(lambda: fleet.ground.alive >= {0, 1})
            link.cut(True)
            await until(lambda: agent.phase is Phase.LINK_LOST, why="link_lost")
            await until(lambda: 1 not in fleet.ground.alive, why="token withdrawn")
            assert 0 in fleet.ground.alive
            assert fleet.state(1) is None  # its state went with its token
            ack = await fleet.send(1, Action.HOLD)
            assert not ack.ok and "link_lost" in ack.reason, ack
            await asyncio.sleep(0.5)
            assert fleet.state(1) is None  # and nothing is published while it is lost

            link.cut(False)
            await until(lambda: 1 in fleet.ground.alive, why="token back")
            await until(lambda: agent.phase is Phase.MONITORING, why="rejoined")
            assert link.mode is FlightMode.GUIDED
            await until(lambda: (s := fleet.state(1)) and s.phase == "monitoring")
            assert fleet.agents[0].phase is Phase.MONITORING

    asyncio.run(main())


def test_low_battery_leaves_the_network_then_returns(caplog):
    log = PhaseLog(caplog)
    config = config_with(agent__leave_announce_s=1.0)

    async def main() -> None:
        async with flying(config, {0: "fake:home=300,300"}) as fleet:
            agent, link = fleet.agents[0], fleet.link(0)
            await take_off(fleet, 0)
            assert not agent.leaving
            link.battery = 0.2  # below agent.low_battery (0.25)

            def leaving_in_flight() -> bool:
                s = fleet.state(0)
                return (
                    s is not None
                    and s.phase in ("joining", "monitoring", "holding")
                    and Flag.LEAVING | Flag.LOW_BATTERY in Flag(s.flags)
                )

            await until(leaving_in_flight, why="announcing LEAVING before returning")
            assert agent.leaving
            await until(lambda: agent.phase is Phase.RETURNING, why="returning")
            assert link.mode is FlightMode.RTL
            low = next(
                r.created
                for r in caplog.records
                if getattr(r, "event", "") == "battery low: leaving the network"
            )
            assert log.first(0, Phase.RETURNING) - low >= 0.9 * config.agent.leave_announce_s
            s = await until(lambda: (s := fleet.state(0)) and s.phase == "returning" and s)
            assert Flag.LEAVING | Flag.LOW_BATTERY in Flag(s.flags) and s.battery == 0.2
            ack = await fleet.send(0, Action.RESUME)
            assert not ack.ok and "low battery" in ack.reason, ack

    asyncio.run(main())


def test_low_battery_is_announced_on_the_ground():
    async def main() -> None:
        async with flying(BASE, {2: "fake:home=300,300&battery=0.1"}) as fleet:
            s = await until(lambda: fleet.state(2))
            assert Flag.LOW_BATTERY in Flag(s.flags) and Flag.ON_GROUND in Flag(s.flags)
            assert s.battery == pytest.approx(0.1) and s.role is Role.MONITOR

    asyncio.run(main())


def test_coverage_mode_opens_the_net_from_the_roots_time_and_keeps_a_reached_target():
    """``agent.formation: coverage``: the root starts its network's lattice when it begins
    monitoring and its beacon carries that time; the member takes its site a lattice step
    out once the net is open, and a relocated root stays on its target (the block is
    anchored there) instead of clearing it and returning to the field's middle."""
    from swarmctl.demo.plan import coverage_config

    config = coverage_config(BASE, 2).with_overrides(
        {"coverage.spread_hold_s": 0.5, "coverage.spread_rate_m_s": 20.0}  # open in ~2 s
    )
    rho, box = config.coverage_spacing(), config.field_box()
    mid = ((box.x_min + box.x_max) / 2, (box.y_min + box.y_max) / 2)

    async def main() -> None:
        vehicles = {0: f"fake:home={mid[0]},{mid[1]}", 1: f"fake:home={mid[0] + 10},{mid[1]}"}
        async with flying(config, vehicles) as fleet:
            began = time.time()
            await take_off(fleet, 0, 1)
            root, member = fleet.agents[0], fleet.agents[1]
            b = await until(lambda: (b := fleet.ground.beacon(0)) and b.lattice_t0 and b,
                            20.0, why="the root's beacon with its lattice's time")  # a loaded CI
            assert began <= b.lattice_t0 <= time.time()
            # on its own clock (here the same one), less the beacon's delivery delay
            await until(lambda: member.membership.lattice_t0 is not None, why="adopted")
            assert abs(member.membership.lattice_t0 - b.lattice_t0) < 0.5

            def gap() -> float:
                return math.dist(member.centre or (0, 0), root.centre or (0, 0))

            await until(lambda: abs(gap() - rho) < 1.0, 15.0, why=f"a site {rho:g} m out")
            target = (root.centre[0] - 2.0, root.centre[1])
            ack = await fleet.send(0, Action.RELOCATE, point=target)
            assert ack.ok, ack
            await until(lambda: math.dist(root.centre, target) < 1e-6, 10.0, why="arrived")
            await asyncio.sleep(3 * config.sim.dt_s)
            assert math.dist(root.centre, target) < 1e-6  # still there
            assert fleet.ground.beacon(0).target == target  # the beacon still says where
            assert abs(gap() - rho) < 2.0

    asyncio.run(main())
