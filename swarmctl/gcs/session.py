"""A ground station on the fleet's network: its session opened, the swarm heard, closed."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable

from swarmctl.config import Config
from swarmctl.gcs.station import GroundStation, warm_up
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.session import (
    SessionError,
    ZenohOptions,
    check_unsigned_states,
    command_key,
    fleet_key,
)

CLOSE_TIMEOUT_S = 10.0


@contextlib.asynccontextmanager
async def ground_station(
    config: Config,
    zenoh: ZenohOptions,
    before_start: Callable[[GossipNode], None] | None = None,
    key_optional: bool = False,
    commanding: bool = False,
) -> AsyncIterator[GroundStation]:
    """A station that has listened long enough to hear every drone that is up.
    ``before_start(node)`` runs before the node subscribes (a recorder misses nothing).
    ``commanding``: it must be able to sign commands (the ground station's private key);
    else it signs them if that key is there. ``key_optional``: without the fleet key,
    watch unsigned states only (no commands)."""
    try:
        key = fleet_key(config)
    except SessionError:
        if not key_optional or config.gossip.sign_states:
            raise
        key = None
    check_unsigned_states(config, zenoh)
    try:
        commands = command_key(config, private=True) if key is not None else None
    except SessionError:
        if commanding:
            raise
        commands = None
    # the view's kernels load (or compile) before the session opens: on the loop they
    # would block it for ~1 s, and the first view would show states that old
    warm_up(config.uav.comm_range_m)
    transport = await zenoh.open(batched=True)  # a ground station hears the whole fleet
    node = GossipNode(transport, config.gossip, key, None, commands=commands)
    try:
        if before_start is not None:
            before_start(node)
        await node.start()
        station = GroundStation(node, config)
        await station.settle()
        yield station
    finally:
        await asyncio.wait_for(node.close(), CLOSE_TIMEOUT_S)
