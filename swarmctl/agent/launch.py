"""Building agents from a config, and running one or many of them in one process.

``swarmctl agent`` runs one (the companion computer's job); ``swarmctl launch`` runs N as
tasks of one event loop for mock and SITL fleets. Each agent has its own vehicle link and
its own identity on the wire; the agents of one process share one Zenoh session and one
``GossipHub``, so each gossip message is verified and decoded once per process. They
still meet only over Zenoh: an agent's state reaches its neighbour in the same process
through the session, as it would reach one on another drone.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gc
import logging
import signal
from collections.abc import Callable, Sequence
from pathlib import Path

import msgspec

from swarmctl.agent.control import warm_up
from swarmctl.agent.outbox import OutboxError
from swarmctl.agent.phases import Custody
from swarmctl.agent.runtime import Agent
from swarmctl.config import Config
from swarmctl.gossip.hub import GossipHub
from swarmctl.gossip.keyfiles import write_file
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.session import (
    SessionError,
    ZenohOptions,
    check_unsigned_states,
    command_key,
    fleet_key,
    fleet_of,
)
from swarmctl.gossip.transport import Transport
from swarmctl.vehicle.link import open_link
from swarmctl.vehicle.settings import LinkSettings

_log = logging.getLogger(__name__)
HOLD_ON_EXIT_S = 3.0


class LaunchError(SessionError):
    """Something the operator must fix before agents can start (one line)."""


class AgentsFailed(RuntimeError):
    """Every agent of the process ended on its own (not a user error: exit code 1)."""


def link_settings(config: Config) -> LinkSettings:
    """The link's options, with the fleet's origin and S_max as the speed clamp."""
    speed = min(config.link.max_speed_m_s, config.uav.speed_m_s)
    options = msgspec.structs.replace(config.link, max_speed_m_s=speed)
    return LinkSettings.of(options, fleet_of(config).geo_origin)


async def run_agent(agent: Agent) -> None:
    """Run until cancelled; on the way out hold the drone it flies (so it does not wait for
    the autopilot's failsafe) and close the link and the session."""
    try:
        await agent.gossip.start()
        await agent.run()
    finally:
        # only a drone it flies: a pilot's, a failsafe's, a landing or an RTL stay theirs
        flying = agent.state.custody is Custody.STREAMING
        if agent.hold_on_exit and flying and agent.link.healthy:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(agent.link.hold(), HOLD_ON_EXIT_S)
                agent.custody.save(Custody.HELD, agent.link)  # the next agent resumes it
        with contextlib.suppress(Exception):
            await asyncio.wait_for(agent.link.close(), 5.0)
        with contextlib.suppress(Exception):
            await asyncio.wait_for(agent.gossip.close(), 5.0)


async def start_agents(
    config: Config,
    ids: Sequence[int],
    vehicles: Sequence[str],
    zenoh: ZenohOptions,
    wrap: Callable[[Transport], Transport] | None = None,
) -> list[Agent]:
    """Agents for ``ids``, each with its vehicle link, on one shared zenoh session (not yet
    started). Everything the operator can get wrong is checked before the session opens.
    ``wrap``: the session seen through it (a drill's swarmctl.gossip.faulty)."""
    if len(ids) != len(vehicles):
        raise LaunchError("one vehicle connection per agent id is needed")
    if len(set(ids)) != len(ids):
        raise LaunchError("agent ids repeat: each agent needs an id of its own")
    key, settings, fleet = fleet_key(config), link_settings(config), fleet_of(config)
    commands = command_key(config, private=False)  # drones verify, never sign, commands
    check_unsigned_states(config, zenoh)
    warm_up(config.flown_params(), config.field_box())
    try:
        links = [open_link(vehicle, settings) for vehicle in vehicles]
    except ValueError as err:
        raise LaunchError(str(err)) from None
    transport: Transport = await zenoh.open(batched=len(ids) > 1)  # one alone: callbacks
    if wrap is not None:
        transport = wrap(transport)
    hub = GossipHub(transport, config.gossip, key, fleet_size=fleet.size, commands=commands)
    public = Path(fleet.command_key_file)  # a rotated key is kept where the old one was
    hub.keep_command_key = lambda new: write_file(public, new.public_text(), 0o644)
    agents: list[Agent] = []
    try:
        for k, (node_id, link, vehicle) in enumerate(zip(ids, links, vehicles, strict=True)):
            reopen = functools.partial(open_link, vehicle, settings)
            gossip = GossipNode.on(hub, node_id)
            agents.append(Agent(node_id, link, gossip, config, reopen=reopen, port_offset=k))
    except BaseException as err:  # nothing half-done: the queues and the session close
        for agent in agents:
            if agent.reporter is not None:
                agent.reporter.outbox.close()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(hub.close(), 5.0)
        if isinstance(err, OutboxError):
            raise LaunchError(str(err)) from None
        raise
    return agents


async def launch(
    config: Config,
    ids: Sequence[int],
    vehicles: Sequence[str],
    zenoh: ZenohOptions,
    stop: asyncio.Event | None = None,
    ready: Callable[[], None] | None = None,
    freeze: bool = False,
) -> None:
    """Run the agents until ``stop`` is set or SIGINT/SIGTERM/SIGHUP arrives; ``ready`` is
    called once they are built (links parsed, session open). ``freeze`` (a process of its
    own, the CLI): what start-up built (modules, kernels, agents) is moved out of the
    garbage collector's way, whose full passes over those ~10^6 objects were the force
    loops' 100-150 ms hiccups with 100 agents in a process."""
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # SIGHUP: the ssh session
        with contextlib.suppress(ValueError, RuntimeError):  # not the main thread
            loop.add_signal_handler(sig, stop.set)
    agents = await start_agents(config, ids, vehicles, zenoh)
    try:
        if ready is not None:
            ready()
    except BaseException:  # the parent is gone: nobody supervises, do not fly
        await asyncio.wait_for(agents[0].gossip.hub.close(), 5.0)
        raise
    if freeze:
        gc.collect()
        gc.freeze()
    tasks = [asyncio.create_task(run_agent(a), name=f"agent {a.node_id}") for a in agents]
    for task in tasks:  # one agent failing must not take the others down
        task.add_done_callback(_report)
    _log.info("%d agents running", len(agents))
    stopping = asyncio.create_task(stop.wait())
    try:
        await asyncio.wait([stopping, asyncio.gather(*tasks, return_exceptions=True)],
                           return_when=asyncio.FIRST_COMPLETED)  # fmt: skip
        if not stop.is_set():  # every agent ended by itself: a bug, say so and exit
            raise AgentsFailed(f"all {len(tasks)} agents stopped; see the log for why")
    finally:
        stopping.cancel()
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


def _report(task: asyncio.Task[None]) -> None:
    if not task.cancelled() and task.exception() is not None:
        _log.error("%s ended: %r", task.get_name(), task.exception())
