"""A FaultyTransport loses and cuts what its session receives, as a drill asks, seeded."""

from __future__ import annotations

import asyncio
import time

import pytest

from swarmctl.gossip.faulty import FaultyTransport, GossipFaults, middle_gap, peek, wall
from swarmctl.gossip.messages import Ack, Action, Command, NodeState, Role, RootBeacon, encode
from swarmctl.gossip.node import GossipNode, NoAnswer
from swarmctl.gossip.security import FleetKey, Signer
from swarmctl.gossip.settings import GossipSettings
from swarmctl.gossip.transport import MemoryBus, MemoryTransport
from tests import virtual_time
from tests.keys import DRONES, GCS

KEY = FleetKey(b"f" * 32)
SETTINGS = GossipSettings(fleet="faulty")


def state(node: int, seq: int, x: float = 0.0) -> NodeState:
    return NodeState(node, 0, Role.MONITOR, time.time(), seq, (x, 0.0), (x, 0.0), (0.0, 0.0),
                     20.0, 1.0, 0.9, "guided")  # fmt: skip


async def deliveries(faults: GossipFaults, payloads: list[bytes], node: int = 3, seed: int = 0):
    bus = MemoryBus()
    got: list[bytes] = []
    receiver = FaultyTransport(MemoryTransport(bus), faults, node=node, seed=seed)
    receiver.subscribe("t/**", lambda key, payload: got.append(payload))
    sender = MemoryTransport(bus)
    for p in payloads:
        sender.put("t/x", p)
    await asyncio.sleep(0.05)
    return got


def test_losses_are_the_share_asked_for_and_the_same_with_the_same_seed():
    payloads = [bytes([i % 256, i // 256]) for i in range(2000)]
    a = virtual_time.run(deliveries(GossipFaults(loss=0.3), payloads))
    b = virtual_time.run(deliveries(GossipFaults(loss=0.3), payloads))
    other_drone = virtual_time.run(deliveries(GossipFaults(loss=0.3), payloads, node=4))
    assert a == b  # seeded: the same drone loses the same messages
    assert a != other_drone  # each drone's radio on its own
    assert 0.27 <= 1 - len(a) / len(payloads) <= 0.33
    faults = GossipFaults(loss=0.0)
    assert virtual_time.run(deliveries(faults, payloads)) == payloads and not faults.counters


def test_a_cut_sees_the_receiver_and_the_message_inside_its_signature():
    signer = Signer(KEY, time.time)
    east, west = signer.seal(encode(state(1, 1, x=500.0))), signer.seal(encode(state(2, 1)))
    seen = []

    def cut(receiver, key, msg):
        seen.append((receiver, key, msg.id if msg is not None else None))
        return isinstance(msg, NodeState) and msg.pos[0] > 100.0

    faults = GossipFaults(cut=cut)
    got = virtual_time.run(deliveries(faults, [east, west, b"junk"]))
    assert got == [west, b"junk"]  # junk is the gossip's to refuse, not the cut's
    assert seen == [(3, "t/x", 1), (3, "t/x", 2), (3, "t/x", None)]
    assert faults.counters == {"cut": 1}
    assert peek(encode(state(5, 1))).id == 5 and peek(b"\x00") is None


def test_a_wall_keeps_the_halves_it_cut_apart_wherever_they_fly_after():
    cut = wall(100.0, {1: (50.0, 0.0), 2: (60.0, 9.0), 3: (150.0, 0.0)})
    west, east = state(1, 1, x=50.0), state(3, 1, x=150.0)
    drifted = state(3, 2, x=90.0)  # drone 3 flew past the wall: still the east half
    assert cut(2, "k", west) is False and cut(3, "k", east) is False
    assert cut(2, "k", east) and cut(3, "k", west) and cut(2, "k", drifted)
    beacon = RootBeacon(0, 3, time.time(), 1, (150.0, 0.0), None, 1)  # by its root's side
    assert cut(1, "k", beacon) and not cut(3, "k", beacon)
    assert not cut(7, "k", east) and not cut(None, "k", east)  # unknown drones pass
    assert not cut(1, "k", Command("c", 3, Action.HOLD, time.time()))  # commands pass
    assert middle_gap([0.0, 10.0, 20.0, 60.0, 70.0, 80.0]) == 40.0


def test_a_lost_command_is_not_answered_and_the_sender_times_out():
    async def main() -> None:
        bus = MemoryBus()
        faults = GossipFaults(loss=1.0)
        drone = GossipNode(FaultyTransport(MemoryTransport(bus), faults, node=1), SETTINGS, KEY,
                           node_id=1, commands=DRONES)  # fmt: skip
        await drone.start()
        answered = []

        async def handle(cmd: Command) -> Ack:
            answered.append(cmd.id)
            return Ack(cmd.id, 1, True, "ok")

        drone.serve_commands(handle)
        ground = GossipNode(MemoryTransport(bus), SETTINGS, KEY, None, commands=GCS)
        await ground.start()
        cmd = Command("c-1", 1, Action.HOLD, time.time())
        with pytest.raises(NoAnswer):
            await ground.command(cmd, 0.3)
        assert answered == [] and faults.counters["lost"] >= 1
        faults.loss = 0.0  # the radio back: the same command is answered
        ack = await ground.command(cmd, 1.0)
        assert ack.ok and answered == ["c-1"]
        # an answer lost after the drone acted: the retry of the same id is answered from
        # the drone's cache, not acted on again
        faults.loss = 0.5
        lost_before = faults.counters["lost answers"]
        acks = []
        for i in range(6):
            again = Command(f"c-{i + 2}", 1, Action.HOLD, time.time())
            for _ in range(4):  # the ground station's retries, same id
                try:
                    acks.append(await ground.command(again, 0.3))
                    break
                except NoAnswer:
                    continue
        assert faults.counters["lost answers"] > lost_before
        assert len(answered) == len(set(answered))  # each id acted on once at most
        assert all(a.ok for a in acks) and len(acks) >= 3
        await ground.close()
        await drone.close()

    virtual_time.run(main())
