"""Gossip behaviour over both transports: Zenoh peers on loopback and the in-memory bus.

Zenoh sessions are peers with explicit 127.0.0.1 endpoints and multicast scouting off:
each listens on its own port and connects to the ones before it (a full mesh, no router).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import AsyncIterator

import pytest

from swarmctl.gossip.messages import (
    Ack,
    Action,
    Command,
    Detection,
    NodeState,
    Role,
    RootBeacon,
    decode,
    encode,
)
from swarmctl.gossip.node import GossipNode, NoAnswer
from swarmctl.gossip.security import CommandKey, CommandSigner, FleetKey, Signer, Verifier
from swarmctl.gossip.settings import GossipSettings
from swarmctl.gossip.transport import MemoryBus, MemoryTransport, Transport
from swarmctl.gossip.zenoh_transport import ZenohTransport, zenoh_config
from tests.keys import DRONES, GCS

pytestmark = pytest.mark.timeout(60)
FABRICS = pytest.mark.parametrize("fabric", ["memory", "zenoh"])
KEY = FleetKey(b"fleet-key-for-tests-0123456789ab")
SETTINGS = GossipSettings(fleet="test", neighbour_timeout_s=0.6, command_timeout_s=1.0)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.asynccontextmanager
async def transports(fabric: str, n: int) -> AsyncIterator[list[Transport]]:
    opened: list[Transport] = []
    try:
        if fabric == "memory":
            bus = MemoryBus()
            opened = [MemoryTransport(bus) for _ in range(n)]
        else:
            ports = [free_port() for _ in range(n)]
            for i, port in enumerate(ports):
                config = zenoh_config(
                    mode="peer",
                    listen=[f"tcp/127.0.0.1:{port}"],
                    connect=[f"tcp/127.0.0.1:{p}" for p in ports[:i]],
                    multicast_scouting=False,
                )
                # "zenoh-batched": samples polled from ring channels (many-agent processes)
                opened.append(await ZenohTransport.open(config, batched=fabric != "zenoh"))
        yield opened
    finally:
        for t in opened:
            await t.close()


async def nodes(ts: list[Transport], settings: GossipSettings = SETTINGS, **kw) -> list[GossipNode]:
    out = [GossipNode(t, settings, KEY, node_id=i, **kw) for i, t in enumerate(ts)]
    for node in out:
        await node.start((0.0, 0.0))
    await asyncio.sleep(0.3)  # let the mesh and the declarations settle
    return out


def state(node: GossipNode, x: float, y: float, channel: int = 0) -> NodeState:
    return NodeState(
        node.node_id,
        channel,
        Role.MONITOR,
        time.time(),
        node.next_seq(),
        (x, y),
        (x, y),
        (0.0, 0.0),
        50.0,
        30.0,
        0.9,
        "guided",
    )


async def until(condition, timeout_s: float = 3.0) -> float:
    started = time.monotonic()
    while not condition():
        assert time.monotonic() - started < timeout_s, "condition not met in time"
        await asyncio.sleep(0.01)
    return time.monotonic() - started


def heard(node: GossipNode) -> set[int]:
    return {s.id for s in node.neighbours()}


@FABRICS
def test_three_sessions_exchange_states_beacons_and_detections(fabric):
    async def main():
        async with transports(fabric, 3) as ts:
            a, b, c = await nodes(ts)
            seen: list[Detection] = []
            c.on_detection(seen.append)
            for node, x in ((a, 0.0), (b, 150.0), (c, 300.0)):
                node.publish_state(state(node, x, 0.0))
            a.publish_beacon(RootBeacon(0, 0, time.time(), 1, (0.0, 0.0), (500.0, 0.0), 1))
            b.publish_detection(Detection(1, time.time(), (150.0, 0.0), (170.0, 10.0)))
            await until(lambda: heard(a) == {1, 2} and heard(b) == {0, 2} and heard(c) == {0, 1})
            await until(lambda: c.beacon(0) is not None and seen)
            assert c.beacon(0).target == (500.0, 0.0) and seen[0].target == (170.0, 10.0)
            assert [s.pos for s in a.neighbours() if s.id == 2] == [(300.0, 0.0)]
            assert all(n.alive == {0, 1, 2} for n in (a, b, c))
            for n in (a, b, c):
                await n.close()

    asyncio.run(main())


@FABRICS
def test_stale_neighbours_drop_and_old_states_lose(fabric):
    async def main():
        async with transports(fabric, 2) as ts:
            a, b = await nodes(ts)
            b.publish_state(state(b, 10.0, 0.0))
            await until(lambda: heard(a) == {1})
            newest = state(b, 20.0, 0.0)
            b.publish_state(newest)
            await until(lambda: a.neighbours()[0].pos == (20.0, 0.0))
            older = NodeState(
                1,
                0,
                Role.MONITOR,
                newest.t - 1.0,
                newest.seq + 5,
                (99.0, 0.0),
                (99.0, 0.0),
                (0.0, 0.0),
                50.0,
                30.0,
                0.9,
                "guided",
            )
            b.publish_state(older)  # delayed in the network: must not overwrite the newer one
            await asyncio.sleep(0.1)
            assert a.neighbours()[0].pos == (20.0, 0.0) and a.counters["old state"] == 1
            dropped_after = await until(lambda: heard(a) == set(), 2.0)  # b goes quiet
            assert dropped_after > 0.3  # kept for neighbour_timeout_s (0.6 s), not less
            for n in (a, b):
                await n.close()

    asyncio.run(main())


@FABRICS
def test_a_closed_session_is_seen_gone_within_a_second(fabric):
    async def main():
        async with transports(fabric, 3) as ts:
            a, b, c = await nodes(ts, GossipSettings(fleet="test", neighbour_timeout_s=30.0))
            c.publish_state(state(c, 5.0, 5.0))
            await until(lambda: 2 in heard(a) and 2 in b.alive)
            closed = time.monotonic()
            await c.close()
            await until(lambda: 2 not in a.alive and 2 not in b.alive, 1.0)
            assert time.monotonic() - closed < 1.0
            assert 2 not in heard(a)  # gone from the table at once, not after 30 s
            for n in (a, b):
                await n.close()

    asyncio.run(main())


@FABRICS
def test_command_round_trip_is_idempotent(fabric):
    async def main():
        async with transports(fabric, 2) as ts:
            gcs_t, drone_t = ts
            drone = GossipNode(drone_t, SETTINGS, KEY, node_id=4, commands=DRONES)
            gcs = GossipNode(gcs_t, SETTINGS, KEY, node_id=None, commands=GCS)
            calls: list[Command] = []

            async def handle(cmd: Command) -> Ack:
                calls.append(cmd)
                return Ack(
                    cmd.id,
                    4,
                    cmd.action is Action.HOLD,
                    "" if cmd.action is Action.HOLD else "only holds today",
                )

            drone.serve_commands(handle)
            await drone.start((0.0, 0.0))
            await gcs.start()
            await asyncio.sleep(0.3)
            hold = Command("c-1", 4, Action.HOLD, time.time())
            assert await gcs.command(hold) == Ack("c-1", 4, True, "")
            assert await gcs.command(hold) == Ack("c-1", 4, True, "")  # a retry: answered again
            assert len(calls) == 1  # ... but done once
            land = await gcs.command(Command("c-2", 4, Action.LAND, time.time()))
            assert not land.ok and land.reason == "only holds today"
            with pytest.raises(NoAnswer):
                await gcs.command(Command("c-3", 9, Action.HOLD, time.time()), timeout_s=0.5)
            await gcs.close()
            await drone.close()

    asyncio.run(main())


@FABRICS
def test_refused_commands_name_their_reason(fabric):
    async def main():
        async with transports(fabric, 2) as ts:
            gcs_t, drone_t = ts
            drone = GossipNode(drone_t, SETTINGS, KEY, node_id=4, commands=DRONES)
            calls: list[Command] = []

            async def handle(cmd: Command) -> Ack:
                calls.append(cmd)
                return Ack(cmd.id, 4, True)

            drone.serve_commands(handle)
            await drone.start((0.0, 0.0))
            gcs = GossipNode(gcs_t, SETTINGS, KEY, node_id=None, commands=GCS)
            await gcs.start()
            await asyncio.sleep(0.3)
            key = gcs.keys.cmd(4)
            verifier = Verifier(KEY, time.time)

            async def ask(payload: bytes) -> Ack:  # a raw query, so the payload can be bad
                replies = await gcs_t.query(key, payload, 1.0)
                assert len(replies) == 1
                return decode(verifier.open(replies[0]))

            cmd = Command("c-9", 4, Action.HOLD, time.time())
            body = encode(cmd)
            signer = CommandSigner(GCS, time.time)
            forged = bytearray(signer.seal(body))
            forged[-1] ^= 1  # the signature's last bit
            cases = {
                "unsigned": body,
                # the fleet key is on every drone: a captured one must command nothing
                "not signed by the ground station": Signer(KEY, time.time).seal(body),
                "wrong key": CommandSigner(CommandKey.generate(), time.time).seal(body),
                "bad signature": bytes(forged),
                "expired": CommandSigner(GCS, lambda: time.time() - 60.0).seal(body),
            }
            for reason, payload in cases.items():
                ack = await ask(payload)
                assert not ack.ok and ack.reason == reason and ack.node == 4
            sealed = signer.seal(body)
            assert (await ask(sealed)).ok
            again = await ask(sealed)  # the same bytes captured and sent again
            assert not again.ok and again.reason == "replayed"
            wrong = signer.seal(encode(Command("c-10", 5, Action.HOLD, time.time())))
            assert (await ask(wrong)).reason == "command is for node 5"
            assert [c.id for c in calls] == ["c-9"]
            for reason in [*cases, "replayed"]:
                assert drone.counters[f"refused {reason}"] == 1, reason
            await gcs.close()
            await drone.close()

    asyncio.run(main())


@FABRICS
def test_unsigned_or_foreign_states_are_dropped_and_counted(fabric):
    async def main():
        async with transports(fabric, 2) as ts:
            a, b = await nodes(ts)
            fake = state(b, 1.0, 1.0)
            key = a.keys.state(a.keys.cell_of(1.0, 1.0), 1)
            ts[1].put(key, encode(fake))  # a stranger on the radio network, no fleet key
            ts[1].put(key, Signer(FleetKey(b"y" * 32), time.time).seal(encode(fake)))
            ts[1].put(key, b"\x00garbage")
            await until(lambda: sum(v for k, v in a.counters.items() if "refused" in k) >= 3)
            assert heard(a) == set()
            assert a.counters["refused unsigned"] == 2 and a.counters["refused wrong key"] == 1
            for n in (a, b):
                await n.close()

    asyncio.run(main())


@FABRICS
def test_sharded_nodes_hear_nearby_states_and_not_far_ones(fabric):
    async def main():
        settings = GossipSettings(fleet="test", sharding="on", cell_m=200.0)
        async with transports(fabric, 4) as ts:
            near, also_near, far, gcs_t = ts
            a = GossipNode(near, settings, KEY, node_id=0)
            b = GossipNode(also_near, settings, KEY, node_id=1)
            c = GossipNode(far, settings, KEY, node_id=2)
            gcs = GossipNode(gcs_t, settings, KEY, node_id=None)
            await a.start((100.0, 100.0))
            await b.start((350.0, 100.0))  # the next cell east
            await c.start((1500.0, 1500.0))  # many cells away
            await gcs.start()
            await asyncio.sleep(0.3)

            def publish_all():
                a.publish_state(state(a, 100.0, 100.0))
                b.publish_state(state(b, 350.0, 100.0))
                c.publish_state(state(c, 1500.0, 1500.0))

            publish_all()
            await until(lambda: heard(a) == {1} and heard(b) == {0} and heard(gcs) == {0, 1, 2})
            await asyncio.sleep(0.2)
            assert heard(c) == set() and 2 not in heard(a)
            assert a.sharded and not gcs.sharded
            # c flies over to the others; its subscriptions follow it across cell borders
            c.set_position(120.0, 300.0)
            await asyncio.sleep(0.3)  # new subscriptions propagate
            a.publish_state(state(a, 100.0, 100.0))
            b.publish_state(state(b, 350.0, 100.0))
            c.publish_state(state(c, 120.0, 300.0))
            await until(lambda: heard(c) == {0, 1} and 2 in heard(a))
            for n in (a, b, c, gcs):
                await n.close()

    asyncio.run(main())
