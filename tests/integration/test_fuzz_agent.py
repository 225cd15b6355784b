"""Hostile gossip against flying agents (issue 16, end to end): two agents on fake
vehicles monitor while a fleet-key holder sends every bad value of every field
(tests/fuzz_support.BAD) as states and beacons, and the ground station's key holder as
commands. Their setpoints stay finite
and within S_max, no loop tick fails, and good commands still work afterwards.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from swarmctl.gossip.messages import Action
from swarmctl.gossip.security import Signer
from swarmctl.gossip.transport import MemoryTransport
from tests.fuzz_support import (
    BAD,
    BUILD,
    command_sealed,
    encode_raw,
    increase,
    key_id,
    record,
    report,
)
from tests.integration.test_agent_shell import BASE, KEY, flying, take_off, until

pytestmark = pytest.mark.timeout(60)
SEAL = Signer(KEY, time.time)  # the agents' fleet key: what a fleet member signs with


@pytest.fixture(scope="module", autouse=True)
def _totals():
    yield
    print("\n" + report("agent"))


def test_hostile_gossip_never_reaches_the_setpoints_and_commands_still_work():
    async def main() -> None:
        async with flying(BASE, {0: "fake:home=300,300", 1: "fake:home=330,300"}) as fleet:
            await take_off(fleet, 0, 1)
            agents = fleet.agents
            hub = agents[1].gossip.hub
            bus = hub.transport.bus
            stranger = MemoryTransport(bus)
            before = {n: dict(a.gossip.counters) for n, a in agents.items()}
            s_max = BASE.flown_params().s_max
            sent = answered = 0
            for kind in ("state", "beacon", "command"):
                for name, values in BAD[kind].items():
                    for value in values:
                        # near drone 1 and on its channel, so that a taken one would count
                        base = {"pos": [331.0, 300.0], "centre": [331.0, 300.0]} \
                            if kind == "state" else {}  # fmt: skip
                        if kind == "beacon":
                            base = {"channel": 0, "root": 0, "epoch": 10**6}
                        fields = BUILD[kind](**{**base, name: value})
                        if kind == "command":
                            payload = command_sealed(encode_raw(fields))
                            replies = await stranger.query(hub.keys.cmd(1), payload, 1.0)
                            answered += len(replies)
                        else:
                            node = key_id(kind, fields)
                            key = (hub.keys.state((2, 2), node) if kind == "state"
                                   else hub.keys.root(node))  # fmt: skip
                            stranger.put(key, SEAL.seal(encode_raw(fields)))
                        sent += 1
                        await asyncio.sleep(0.01)
                        for agent in agents.values():
                            sp = agent.controller.setpoint
                            assert all(math.isfinite(v) for v in sp), (kind, name, value, sp)
                            assert math.hypot(*sp) <= s_max, (kind, name, value, sp)
            assert answered == sum(len(v) for v in BAD["command"].values())
            await asyncio.sleep(0.5)  # a few more force and safety periods on what was heard
            for n, agent in agents.items():
                assert agent.errors == 0, n  # no tick failed on anything it heard
                assert agent.membership.epoch < 10**6, agent.membership  # no bad beacon taken
                assert all(math.isfinite(v) for v in fleet.link(n)._guard.current().velocity)
            up = increase(before[1], agents[1].gossip.counters)
            assert up["refused hostile"] + up["refused malformed"] == sent, up
            # the doors still work: hold and resume; the hostile epoch never made it in, so
            # drone 1 founds its own channel and its beacon goes out
            assert (await fleet.send(1, Action.HOLD)).ok
            assert (await fleet.send(1, Action.RESUME)).ok
            ack = await fleet.send(1, Action.SET_CHANNEL, channel=1)
            assert ack.ok, ack
            await until(lambda: fleet.ground.beacon(1), why="drone 1's beacon as root")
            # a channel nobody leads (2**31 - 1) is the operator's to ask: taken, harmless
            ack = await fleet.send(0, Action.SET_CHANNEL, channel=2**31 - 1)
            assert ack.ok and agents[0].membership.channel == 2**31 - 1, ack
            assert (await fleet.send(0, Action.MERGE_INTO, channel=0)).ok
            record("agent end to end", {"inputs": sent, "command answers": answered, **up})

    asyncio.run(main())
