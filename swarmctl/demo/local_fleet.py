"""A whole fleet on this machine: Zenoh router, sitl_mock vehicles, agents, an observer.

For integration tests, benchmarks and the demo. Everything binds 127.0.0.1 (the router on
a free port, the mock on ephemeral ports), multicast scouting is off, and ``close`` stops
every part with deadlines, also after a failure. The vehicles' homes sit on a grid whose
first corner is the field's centre, so the fleet starts inside the geofence.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import random
import socket
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field

import msgspec
import numpy as np
import zenoh

from sitl_mock.fleet import FleetConfig, SimVehicle, home_offsets
from sitl_mock.modes import Personality
from sitl_mock.server import FleetThread, MockServer
from swarmctl.agent.launch import run_agent, start_agents
from swarmctl.agent.runtime import Agent
from swarmctl.config import Config
from swarmctl.geo import enu_to_geodetic
from swarmctl.gossip.faulty import FaultyTransport, GossipFaults
from swarmctl.gossip.keyfiles import init_keys
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.router import router_config
from swarmctl.gossip.security import CommandKey, FleetKey
from swarmctl.gossip.session import ZenohOptions

CLOSE_TIMEOUT_S = 10.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def consecutive_udp_ports(count: int) -> int:
    """A base port with ``count`` free UDP ports after it on 127.0.0.1 (a mock fleet
    binds vehicle i on base + i, as PX4 SITL instances do)."""
    rng = random.Random()
    for _ in range(50):
        base = rng.randrange(20000, 65536 - count)
        socks = []
        try:
            for port in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port range")


def mock_origin(
    config: Config, shift_m: tuple[float, float] = (0.0, 0.0)
) -> tuple[float, float, float]:
    """Where the mock fleet's first home goes: the centre of the field (geodetic), moved
    ``shift_m`` (west, south)."""
    assert config.fleet is not None
    box = config.field_box()
    centre = ((box.x_min + box.x_max) / 2 - shift_m[0], (box.y_min + box.y_max) / 2 - shift_m[1])
    return enu_to_geodetic(*centre, 0.0, config.fleet.geo_origin)


def grid_extent(count: int, spacing_m: float) -> tuple[float, float]:
    """How far the mock fleet's grid of ``count`` homes reaches east and north (m), as
    ``sitl_mock.fleet.home_offsets`` lays them."""
    layout = FleetConfig(count, Personality.PX4, (0.0, 0.0, 0.0), spacing_m=spacing_m)
    north, east = home_offsets(layout, np.random.default_rng(0)).max(axis=0)
    return float(east), float(north)


@dataclass
class LocalFleet:
    config: Config
    count: int
    personality: Personality = Personality.PX4
    spacing_m: float = 20.0
    vehicle_params: dict[str, float] = field(default_factory=dict)  # set on every vehicle
    centred: bool = False  # the grid of homes centred on the field's centre (else from it)
    # gossip faults (swarmctl.gossip.faulty): each agent then has a session of its own, seen
    # through a FaultyTransport, so each drone's radio loses and is cut on its own
    faults: GossipFaults | None = None
    seed: int = 0  # of the faults' losses
    # called on every agent before its task starts (a drill wraps ``handle_command`` here,
    # before ``Agent.run`` hands it to the gossip node)
    prepare: Callable[[Agent], None] | None = None
    agents: list[Agent] = field(default_factory=list)
    tasks: list[asyncio.Task[None]] = field(default_factory=list)
    mock: FleetThread | None = None
    observer: GossipNode | None = None
    endpoint: str = ""
    _router: zenoh.Session | None = None
    _tmp: tempfile.TemporaryDirectory[str] | None = None

    async def __aenter__(self) -> LocalFleet:
        try:
            await self._open()
        except BaseException:
            await self.close()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _open(self) -> None:
        if self.config.fleet is None:
            raise ValueError("config has no fleet section")
        self._tmp = tempfile.TemporaryDirectory(prefix="swarmctl-fleet-")
        keys = init_keys(self._tmp.name)
        fleet = msgspec.structs.replace(
            self.config.fleet, key_file=str(keys.fleet), command_key_file=str(keys.public),
            command_secret_file=str(keys.secret), size=self.count,
        )  # fmt: skip
        self.config = msgspec.structs.replace(self.config, fleet=fleet)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        await self.start_router()
        east, north = grid_extent(self.count, self.spacing_m) if self.centred else (0.0, 0.0)
        origin = mock_origin(self.config, (east / 2, north / 2))
        mock_config = FleetConfig(self.count, self.personality, origin, spacing_m=self.spacing_m)
        self.mock = FleetThread(MockServer(mock_config, base_port=0))
        self.mock.start()
        for i in range(self.count):
            for name, value in self.vehicle_params.items():
                self.mock.call(self.mock.server.faults.set_param, i, name, value)
        vehicles = [f"udpout:127.0.0.1:{port}" for port in self.mock.ports]
        if self.faults is None:
            self.agents = await start_agents(self.config, range(self.count), vehicles, self.zenoh)
        else:
            await self._start_faulty_agents(vehicles)
        if self.prepare is not None:
            for agent in self.agents:
                self.prepare(agent)
        self.tasks = [
            asyncio.create_task(run_agent(a), name=f"agent {a.node_id}") for a in self.agents
        ]
        transport = await self.zenoh.open()
        self.observer = GossipNode(
            transport, self.config.gossip, FleetKey.from_file(keys.fleet), None,
            fleet_size=self.count, commands=CommandKey.from_file(keys.secret, private=True),
        )  # fmt: skip
        await self.observer.start()

    @property
    def zenoh(self) -> ZenohOptions:
        return ZenohOptions(mode="client", connect=(self.endpoint,))

    async def _start_faulty_agents(self, vehicles: list[str]) -> None:
        """One session per agent, each through its FaultyTransport (if one cannot start,
        ``close`` closes those built)."""
        assert self.faults is not None
        for i, vehicle in enumerate(vehicles):
            wrap = functools.partial(FaultyTransport, faults=self.faults, node=i, seed=self.seed)
            self.agents += await start_agents(self.config, [i], [vehicle], self.zenoh, wrap)

    async def start_router(self) -> None:
        """The router on its endpoint (again, after ``stop_router``: the sessions find it
        within ~1 s, see swarmctl.gossip.router.RECONNECT)."""
        router_conf, _ = router_config([self.endpoint])
        self._router = await asyncio.wait_for(asyncio.to_thread(zenoh.open, router_conf), 15)

    async def stop_router(self) -> None:
        """The router gone as a crash would take it: every session loses the others."""
        router, self._router = self._router, None
        if router is not None:
            await asyncio.wait_for(asyncio.to_thread(router.close), CLOSE_TIMEOUT_S)

    async def kill(self, node_id: int, hold: bool = False) -> None:
        """End one agent as a crash would (no hold), or cleanly: its liveliness token and
        command queryable go (the session it shares with the others stays)."""
        agent = self.agents[node_id]
        agent.hold_on_exit = hold
        task = self.tasks[node_id]
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)

    def vehicle(self, node_id: int) -> SimVehicle:
        assert self.mock is not None
        return self.mock.server.fleet.vehicles[node_id]

    async def close(self) -> None:
        for task in self.tasks:
            task.cancel()
        if self.tasks:
            await asyncio.wait(self.tasks, timeout=CLOSE_TIMEOUT_S)
        unstarted, self.agents = self.agents[len(self.tasks) :], self.agents[: len(self.tasks)]
        for agent in unstarted:  # built, never run (start-up failed): no run_agent closes them
            for part in (agent.link, agent.gossip):
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(part.close(), CLOSE_TIMEOUT_S)
        if self.observer is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.observer.close(), CLOSE_TIMEOUT_S)
        if self.mock is not None:
            await asyncio.to_thread(self.mock.stop)
        with contextlib.suppress(Exception):
            await self.stop_router()
        if self._tmp is not None:
            self._tmp.cleanup()
        self.tasks, self.observer, self.mock, self._router, self._tmp = [], None, None, None, None
