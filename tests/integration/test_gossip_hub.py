"""Several agents of one process on one GossipHub: each message is verified and decoded once
per process and every agent hears it; each agent keeps its own identity (token, command
queryable, duplicate-id check); a sharded agent hears only its own block; the session
closes with the last agent. Over both transports (Zenoh: two peer sessions on 127.0.0.1,
multicast scouting off, with samples as callbacks or polled from ring channels, as a
many-agent ``launch`` process takes them)."""

from __future__ import annotations

import asyncio
import time

import pytest

from swarmctl.gossip.hub import GossipHub
from swarmctl.gossip.messages import Ack, Action, Command
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import Verifier
from swarmctl.gossip.settings import GossipSettings
from tests.integration.test_gossip import KEY, SETTINGS, heard, state, transports, until
from tests.keys import DRONES, GCS

pytestmark = pytest.mark.timeout(60)
FABRICS = pytest.mark.parametrize("fabric", ["memory", "zenoh", "zenoh-batched"])


class CountingVerifier(Verifier):
    """The real verifier, counting what it opens."""

    opened = 0

    def open(self, data: bytes) -> bytes:
        self.opened += 1
        return super().open(data)


def counted(hub: GossipHub) -> CountingVerifier:
    verifier = CountingVerifier(KEY, hub.clock, hub.settings.timestamp_window_s)
    hub.verifier = verifier
    return verifier


@FABRICS
def test_agents_of_one_process_verify_each_state_once_and_all_hear_it(fabric):
    async def main():
        async with transports(fabric, 2) as (shared_t, other_t):
            hub = GossipHub(shared_t, SETTINGS, KEY)
            verifier = counted(hub)
            local = [GossipNode.on(hub, i) for i in range(5)]
            remote = GossipNode(other_t, SETTINGS, KEY, node_id=9)
            for node in [*local, remote]:
                await node.start()
            await asyncio.sleep(0.3)
            before = verifier.opened
            remote.publish_state(state(remote, 10.0, 0.0))
            await until(lambda: all(9 in heard(n) for n in local))
            await asyncio.sleep(0.2)  # nothing else arrives: one open for five agents
            assert verifier.opened - before == 1
            # an agent hears its process neighbours (through the session) and never itself
            local[0].publish_state(state(local[0], 0.0, 0.0))
            await until(lambda: all(0 in heard(n) for n in local[1:]) and 0 in heard(remote))
            assert 0 not in heard(local[0]) and not local[0].duplicate_id
            # every agent's liveliness token is its own
            await until(lambda: remote.alive >= {0, 1, 2, 3, 4})
            for node in [*local, remote]:
                await node.close()

    asyncio.run(main())


@FABRICS
def test_each_agent_answers_its_own_commands_and_leaves_alone(fabric):
    async def main():
        async with transports(fabric, 2) as (shared_t, gcs_t):
            hub = GossipHub(shared_t, SETTINGS, KEY, commands=DRONES)
            local = [GossipNode.on(hub, i) for i in range(3)]
            for node in local:
                node.serve_commands(lambda c, me=node.node_id: _ack(c, me))
                await node.start()
            gcs = GossipNode(gcs_t, SETTINGS, KEY, node_id=None, commands=GCS)
            await gcs.start()
            await until(lambda: gcs.alive >= {0, 1, 2})
            for target in range(3):
                ack = await gcs.command(Command(f"c{target}", target, Action.HOLD, time.time()))
                assert ack.ok and ack.node == target and ack.reason == f"held by {target}"
            # one agent ends (a crash of its task): its token goes, the others stay up
            local[1].publish_state(state(local[1], 3.0, 0.0))
            await until(lambda: 1 in heard(local[0]))
            await local[1].close()
            await until(lambda: 1 not in gcs.alive)
            assert gcs.alive >= {0, 2}
            # its process neighbours see it go at once too (their session saw the token go)
            await until(lambda: 1 not in local[0].alive and 1 not in heard(local[0]))
            ack = await gcs.command(Command("c2b", 2, Action.HOLD, time.time()))
            assert ack.ok and ack.node == 2
            # the shared session stays open until the last agent leaves
            local[0].publish_state(state(local[0], 0.0, 0.0))
            await until(lambda: 0 in heard(gcs))
            await local[0].close()
            await local[2].close()
            assert hub._closed
            await gcs.close()

    asyncio.run(main())


async def _ack(cmd: Command, me: int) -> Ack:
    return Ack(cmd.id, me, True, f"held by {me}")


@FABRICS
def test_a_namesake_of_one_local_agent_is_flagged_on_that_agent_only(fabric):
    async def main():
        async with transports(fabric, 2) as (shared_t, other_t):
            hub = GossipHub(shared_t, SETTINGS, KEY)
            a, b = GossipNode.on(hub, 0), GossipNode.on(hub, 1)
            impostor = GossipNode(other_t, SETTINGS, KEY, node_id=1)
            for node in (a, b, impostor):
                await node.start()
            await asyncio.sleep(0.3)
            b.publish_state(state(b, 5.0, 0.0))  # b's own echo: not a namesake
            await until(lambda: 1 in heard(a))
            assert not b.duplicate_id
            impostor._seq = 100  # a namesake's own numbering, not an echo of b's
            impostor.publish_state(state(impostor, 50.0, 0.0))
            await until(lambda: b.duplicate_id)
            assert not a.duplicate_id and b.counters["refused duplicate id"] == 1
            assert next(s for s in a.neighbours() if s.id == 1).pos == (5.0, 0.0)
            for node in (a, b, impostor):
                await node.close()

    asyncio.run(main())


@FABRICS
def test_sharded_agents_share_cells_but_each_hears_only_its_block(fabric):
    async def main():
        settings = GossipSettings(fleet="test", sharding="on", cell_m=200.0)
        async with transports(fabric, 2) as (shared_t, other_t):
            hub = GossipHub(shared_t, settings, KEY, fleet_size=10)
            west, east = GossipNode.on(hub, 0), GossipNode.on(hub, 1)
            far = GossipNode(other_t, settings, KEY, node_id=2)
            await west.start((100.0, 100.0))
            await east.start((900.0, 100.0))  # four cells east: no common cell
            await far.start((900.0, 300.0))
            await asyncio.sleep(0.3)
            far.publish_state(state(far, 900.0, 300.0))  # in east's block, not west's
            await until(lambda: 2 in heard(east))
            await asyncio.sleep(0.2)
            assert 2 not in heard(west)
            # both blocks are subscribed once each; a cell both need is shared
            assert len(hub._cells) == 18
            east.set_position(300.0, 100.0)  # now next to west: 6 cells in common
            assert len(hub._cells) == 12
            await west.close()
            assert len(hub._cells) == 9 and not hub._closed
            for node in (east, far):
                await node.close()

    asyncio.run(main())
