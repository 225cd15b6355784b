"""Whatever arrives from the network, a gossip node neither raises nor stops working."""

from __future__ import annotations

import asyncio
import time

from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.gossip.messages import Ack, NodeState, Role, decode
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import FleetKey, Verifier
from swarmctl.gossip.settings import GossipSettings
from swarmctl.gossip.transport import MemoryBus, MemoryTransport

KEY = FleetKey(b"z" * 32)
SETTINGS = GossipSettings(fleet="fuzz")


@settings(max_examples=60)
@given(st.lists(st.binary(max_size=160), min_size=1, max_size=6))
def test_fuzzed_payloads_are_counted_and_the_node_keeps_working(payloads):
    async def main():
        bus = MemoryBus()
        node = GossipNode(MemoryTransport(bus), SETTINGS, KEY, node_id=1)
        await node.start()
        stranger = MemoryTransport(bus)
        k = node.keys
        for data in payloads:
            for key in (k.state((0, 0), 2), k.root(2), k.detect(2)):
                stranger.put(key, data)
            replies = await stranger.query(k.cmd(1), data, 1.0)
            ack = decode(Verifier(KEY, time.time).open(replies[0]))
            assert isinstance(ack, Ack) and not ack.ok  # answered, and refused
        await asyncio.sleep(0)  # deliveries run
        refused = sum(v for name, v in node.counters.items() if name.startswith("refused"))
        assert refused >= 4 * len(payloads)
        # still fine afterwards: a good state from a fleet member is taken
        member = GossipNode(stranger, SETTINGS, KEY, node_id=2)
        member.publish_state(
            NodeState(
                2,
                0,
                Role.MONITOR,
                time.time(),
                1,
                (1.0, 1.0),
                (1.0, 1.0),
                (0.0, 0.0),
                50.0,
                30.0,
                1.0,
                "guided",
            )
        )
        await asyncio.sleep(0)
        assert [s.id for s in node.neighbours()] == [2]
        await node.close()

    asyncio.run(main())
