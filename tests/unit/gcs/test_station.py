"""The ground station (swarmctl.gcs.station) against scripted stub drones on a memory bus.

Each stub is a real GossipNode serving commands with a scripted handler (answer ok,
refuse, or never answer, per action and per call) and publishing hand-made NodeStates;
the ground station is a node_id=None GossipNode wrapped in GroundStation. The ground
station's command deadline is 0.3 s (a silent drone costs 0.6 s of loop time: one
retry); the stubs' own handler deadline is long, so a silent stub really stays silent.
The loop runs on a virtual clock (tests/virtual_time.py): no wait takes real time.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

import pytest

from swarmctl.config import load_config
from swarmctl.gcs.station import CommandFailed, GroundStation, RotationIncomplete
from swarmctl.gossip.hub import GossipHub
from swarmctl.gossip.messages import Ack, Action, Command, Flag, NodeState, Role
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import CommandKey, FleetKey
from swarmctl.gossip.transport import MemoryBus, MemoryTransport
from tests import virtual_time
from tests.keys import DRONES, GCS

pytestmark = pytest.mark.timeout(30)
KEY = FleetKey(b"s" * 32)
CONFIG = load_config("configs/live.yaml").with_overrides({"gossip.command_timeout_s": 0.3})
DRONE_GOSSIP = CONFIG.with_overrides({"gossip.command_timeout_s": 30}).gossip
OK, REFUSE, SILENT = "ok", "refuse", "silent"
DELIVER_S = 0.05

# A 3 x 3 lattice at 50 m (rho 57, R_comm 60: only orthogonal neighbours), root 0 in the
# middle. BFS from 0 (neighbours by id): 0 finds 1 2 3 4; 1 finds 5 6; 2 finds 7; 3 finds
# 8; 4 finds nothing. Leaves: 4 5 6 7 8.
#
#     7 4 8        y = 300
#     2 0 3        y = 250
#     5 1 6        y = 200
LATTICE = {
    0: (250.0, 250.0),
    1: (250.0, 200.0),
    2: (200.0, 250.0),
    3: (300.0, 250.0),
    4: (250.0, 300.0),
    5: (200.0, 200.0),
    6: (300.0, 200.0),
    7: (200.0, 300.0),
    8: (300.0, 300.0),
}
# Distances to AREA: 8 192 m, 3 227 m (not a leaf), 4 233 m, 6 266 m, 7 277 m, 5 333 m.
AREA = (450.0, 420.0)


@dataclass
class Drone:
    """What one stub drone publishes and how it answers."""

    pos: tuple[float, float]
    channel: int = 0
    role: Role = Role.MONITOR
    flags: int = 0
    script: dict[Action, list[str]] = field(default_factory=dict)  # per call; then ok
    publish: bool = True  # False: the node is up (token) but says nothing


def lattice(**changes: dict) -> dict[int, Drone]:
    drones = {i: Drone(p, role=Role.ROOT if i == 0 else Role.MONITOR) for i, p in LATTICE.items()}
    for name, kw in changes.items():
        for k, v in kw.items():
            setattr(drones[int(name.removeprefix("d"))], k, v)
    return drones


@dataclass
class Fleet:
    gs: GroundStation
    drones: dict[int, Drone]
    nodes: dict[int, GossipNode]
    received: list[tuple[int, Command]]  # (drone, command), in the order they arrived
    logged: list[Command | Ack]  # what a recorder heard on the log topic
    shift: list[float]  # added to the ground station's clock

    def got(self, node: int) -> list[Command]:
        return [c for n, c in self.received if n == node]

    def calls(self) -> list[tuple[int, Action, int | None]]:
        """(drone, action, channel) of every command received, retries collapsed."""
        seen: dict[tuple[int, str], tuple[int, Action, int | None]] = {}
        for n, c in self.received:
            seen.setdefault((n, c.id), (n, c.action, c.channel))
        return list(seen.values())

    async def publish(self) -> None:
        """Every publishing stub announces a fresh state; then let the bus deliver."""
        for i, d in self.drones.items():
            if d.publish:
                node = self.nodes[i]
                self.nodes[i].publish_state(
                    NodeState(
                        i, d.channel, d.role, time.time(), node.next_seq(), d.pos, d.pos,
                        (0.0, 0.0), 20.0, 1.0, math.nan, "guided", flags=d.flags,
                        phase="monitoring",
                    )
                )  # fmt: skip
        await asyncio.sleep(DELIVER_S)


def handler_for(node: int, drone: Drone, fleet: Fleet) -> Callable:
    async def handle(cmd: Command) -> Ack:
        fleet.received.append((node, cmd))
        script = drone.script.get(cmd.action, [])
        what = script.pop(0) if script else OK
        if what == SILENT:
            await asyncio.Event().wait()  # never: the ground station's deadline passes
        return Ack(cmd.id, node, what == OK, "" if what == OK else "scripted refusal")

    return handle


@contextlib.asynccontextmanager
async def fleet_of(drones: dict[int, Drone]) -> AsyncIterator[Fleet]:
    bus = MemoryBus()
    shift = [0.0]
    ground = GossipNode(
        MemoryTransport(bus), CONFIG.gossip, KEY, node_id=None,
        clock=lambda: time.time() + shift[0], commands=GCS,
    )  # fmt: skip
    recorder = GossipNode(MemoryTransport(bus), CONFIG.gossip, KEY, node_id=None)
    nodes = {i: GossipNode(MemoryTransport(bus), DRONE_GOSSIP, KEY, node_id=i, commands=DRONES)
             for i in drones}  # fmt: skip
    fleet = Fleet(GroundStation(ground, CONFIG), drones, nodes, [], [], shift)
    recorder.on_log(fleet.logged.append)
    for node in (ground, recorder, *nodes.values()):
        await node.start()
    for i, node in nodes.items():
        node.serve_commands(handler_for(i, drones[i], fleet))
    try:
        await fleet.publish()
        yield fleet
    finally:
        for node in (*nodes.values(), recorder, ground):
            await node.close()


def run(drones: dict[int, Drone], body: Callable[[Fleet], object]) -> None:
    async def main() -> None:
        async with fleet_of(drones) as fleet:
            await body(fleet)

    virtual_time.run(main())


# --- split ---------------------------------------------------------------------------------


def test_split_founds_the_channel_then_moves_members_then_relocates():
    async def body(f: Fleet) -> None:
        out = await f.gs.split(0, AREA, 2)
        assert out.ok and out.what == "split"
        assert out.channel == 8
        assert set(out.acks) == {8, 4}  # leaves nearest the area; 3 is nearer but no leaf
        assert out.detail == "channel 8: 8, 4"
        assert f.calls() == [
            (8, Action.SET_CHANNEL, 8),
            (4, Action.SET_CHANNEL, 8),
            (8, Action.RELOCATE, 0),  # naming the channel it leaves: kept apart
        ]
        assert f.got(8)[-1].point == AREA
        assert all(not f.got(n) for n in LATTICE if n not in (8, 4))

    run(lattice(), body)


def test_split_member_refusal_rolls_back_every_drone_sent_set_channel():
    drones = lattice(d4={"script": {Action.SET_CHANNEL: [REFUSE]}})

    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed, match=r"rolled back: drones \[4\] did not accept"):
            await f.gs.split(0, AREA, 3)  # plan: 8, 4, 6
        for n in (8, 4, 6):
            channels = [c.channel for c in f.got(n)]
            assert channels == [8, 0], n
            assert f.got(n)[-1].action is Action.MERGE_INTO  # back as a monitor
        assert not any(c.action is Action.RELOCATE for _, c in f.received)
        assert {n for n, _ in f.received} == {8, 4, 6}

    run(drones, body)


def test_split_silent_member_is_retried_then_rolled_back_too():
    drones = lattice(d6={"script": {Action.SET_CHANNEL: [SILENT, SILENT]}})

    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed) as err:
            await f.gs.split(0, AREA, 3)
        msg = str(err.value)
        assert "rolled back: drones [6]" in msg
        assert "6: ground station: no answer within 0.3 s (twice)" in msg
        tries = [c for c in f.got(6) if c.channel == 8]
        assert len(tries) == 2 and tries[0].id == tries[1].id  # one retry, same command id
        assert f.got(6)[-1].channel == 0  # the silent one is put back as well
        for n in (8, 4):
            assert [c.channel for c in f.got(n)] == [8, 0]
        nack = [m for m in f.logged if isinstance(m, Ack) and m.command_id == tries[0].id]
        assert len(nack) == 1 and not nack[0].ok
        assert nack[0].reason.startswith("ground station:")

    run(drones, body)


def test_split_relocate_refused_by_new_root_rolls_back_all():
    drones = lattice(d8={"script": {Action.RELOCATE: [REFUSE]}})

    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed, match=r"rolled back: drones \[8\] did not accept"):
            await f.gs.split(0, AREA, 2)
        calls = f.calls()
        assert calls[:3] == [
            (8, Action.SET_CHANNEL, 8),
            (4, Action.SET_CHANNEL, 8),
            (8, Action.RELOCATE, 0),  # naming the channel it leaves: kept apart
        ]
        assert sorted(calls[3:]) == [(4, Action.MERGE_INTO, 0), (8, Action.MERGE_INTO, 0)]
        for n in (8, 4):
            assert f.got(n)[-1].action is Action.MERGE_INTO and f.got(n)[-1].channel == 0

    run(drones, body)


def test_split_new_root_refusing_its_channel_stops_and_rolls_it_back_alone():
    drones = lattice(d8={"script": {Action.SET_CHANNEL: [REFUSE]}})

    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed, match=r"rolled back: drones \[8\]"):
            await f.gs.split(0, AREA, 2)
        assert f.calls() == [(8, Action.SET_CHANNEL, 8), (8, Action.MERGE_INTO, 0)]

    run(drones, body)


def test_split_unanswered_rollback_is_reported_incomplete():
    drones = lattice(
        d4={"script": {Action.SET_CHANNEL: [REFUSE]}},
        d8={"script": {Action.SET_CHANNEL: [OK], Action.MERGE_INTO: [SILENT, SILENT]}},
    )

    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed) as err:
            await f.gs.split(0, AREA, 2)
        msg = str(err.value)
        assert "4: scripted refusal" in msg
        assert "rollback is incomplete: drones [8] may still be on channel 8" in msg
        assert [c.channel for c in f.got(4)] == [8, 0]
        assert [c.channel for c in f.got(8)] == [8, 0, 0]  # the rollback, retried once

    run(drones, body)


@pytest.mark.parametrize("area", [(590.0, 300.0), (300.0, 10.0), (-5.0, 300.0), (700.0, 700.0)])
def test_split_outside_the_geofence_sends_nothing(area):
    async def body(f: Fleet) -> None:
        assert not f.gs.inside_fence(area)
        assert f.gs.inside_fence((15.0, 585.0))  # the circle radius inside the field
        with pytest.raises(CommandFailed, match=r"split refused: area .* outside the geofence"):
            await f.gs.split(0, area, 2)
        await asyncio.sleep(DELIVER_S)
        assert f.received == [] and f.logged == []

    run(lattice(), body)


@pytest.mark.parametrize("count", [8, 0])
def test_split_count_that_leaves_no_monitor_is_refused(count):
    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed, match="split refused"):
            await f.gs.split(0, AREA, count)
        await asyncio.sleep(DELIVER_S)
        assert f.received == [] and f.logged == []

    run(lattice(), body)


def test_split_refused_when_the_new_root_id_is_a_channel_in_use():
    drones = lattice()
    drones[9] = Drone((550.0, 550.0), channel=8, role=Role.ROOT)  # a channel 8 already flies

    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed, match="drone 8 would found channel 8, in use"):
            await f.gs.split(0, AREA, 2)
        await asyncio.sleep(DELIVER_S)
        assert f.received == []

    run(drones, body)


@pytest.mark.parametrize("flag", [Flag.LEAVING, Flag.ON_GROUND, Flag.HOLDING])
def test_split_skips_drones_not_fit_to_fly_it(flag):
    # 8 is the best leaf for AREA; without it, 3 has no child and becomes the nearest leaf
    drones = lattice(d8={"flags": int(flag)})

    async def body(f: Fleet) -> None:
        out = await f.gs.split(0, AREA, 1)
        assert out.ok and out.channel == 3 and set(out.acks) == {3}
        assert f.got(8) == []

    run(drones, body)


def test_split_of_a_channel_nobody_flies():
    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed, match="channel 5 has no drone flying it"):
            await f.gs.split(5, AREA, 1)
        assert f.received == []

    run(lattice(), body)


# --- relocate, merge ---------------------------------------------------------------------


def test_relocate_goes_to_the_root_only():
    async def body(f: Fleet) -> None:
        out = await f.gs.relocate(0, (400.0, 400.0))
        assert out.ok and set(out.acks) == {0}
        assert [(n, c.action, c.point) for n, c in f.received] == [
            (0, Action.RELOCATE, (400.0, 400.0))
        ]

    run(lattice(), body)


def test_relocate_without_a_root_heard():
    drones = lattice()
    drones[9] = Drone((550.0, 550.0), channel=9)  # a channel of monitors only

    async def body(f: Fleet) -> None:
        for channel in (9, 42):
            with pytest.raises(CommandFailed, match=f"channel {channel}: no root heard"):
                await f.gs.relocate(channel, (400.0, 400.0))
        assert f.received == []

    run(drones, body)


def two_networks(gap: float) -> dict[int, Drone]:
    """Channel 0 (root 0) and channel 3 (root 3) on a line, ``gap`` m apart."""
    east = 200.0 + gap
    return {
        0: Drone((100.0, 100.0), role=Role.ROOT),
        1: Drone((150.0, 100.0)),
        2: Drone((200.0, 100.0)),
        3: Drone((east, 100.0), channel=3, role=Role.ROOT),
        4: Drone((east + 50.0, 100.0), channel=3),
    }


def test_merge_of_networks_in_reach_sends_merge_into_to_every_drone_of_src():
    async def body(f: Fleet) -> None:
        out = await f.gs.merge(3, 0)
        assert out.ok and set(out.acks) == {3, 4} and out.detail == ""
        assert sorted((n, c.action, c.channel) for n, c in f.received) == [
            (3, Action.MERGE_INTO, 0),
            (4, Action.MERGE_INTO, 0),
        ]

    run(two_networks(40.0), body)  # 40 m < rho (57 m): they join at once


def test_a_far_network_is_brought_over_by_its_root_and_joins_within_rho():
    async def body(f: Fleet) -> None:
        async def fly_when_told() -> None:  # the stubs do what a relocated network does
            while not f.got(3):
                await asyncio.sleep(0.02)
            while f.drones[3].pos[0] - 200.0 > 50.0:
                for i in (3, 4):
                    x, y = f.drones[i].pos
                    f.drones[i].pos = (x - 10.0, y)
                await f.publish()
            await f.publish()

        flying = asyncio.create_task(fly_when_told())
        out = await f.gs.merge(3, 0, poll_s=0.02)
        await flying
        assert out.ok and set(out.acks) == {3, 4}
        assert f.calls() == [(3, Action.RELOCATE, None), (3, Action.MERGE_INTO, 0),
                             (4, Action.MERGE_INTO, 0)] or f.calls() == [
            (3, Action.RELOCATE, None), (4, Action.MERGE_INTO, 0), (3, Action.MERGE_INTO, 0)
        ]  # fmt: skip
        assert f.got(3)[0].point == (100.0, 100.0)  # toward root 0's centre
        assert f.drones[3].pos[0] - 200.0 <= 57.0  # joined only once within rho
        assert out.detail == "channel 3 brought within 57 m of channel 0 (from 300 m)"

    run(two_networks(300.0), body)


def test_a_far_network_that_does_not_come_fails_with_the_distance_left():
    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed, match=r"channel 3 is still 300 m from channel 0"):
            await f.gs.merge(3, 0, poll_s=0.02, margin_s=-599.5)  # a budget of 0.5 s
        assert f.calls() == [(3, Action.RELOCATE, None)]  # nobody was told to join

    run(two_networks(300.0), body)


def test_merge_refusals_send_nothing():
    drones = {
        0: Drone((100.0, 100.0), role=Role.ROOT),
        1: Drone((150.0, 100.0)),
        3: Drone((400.0, 100.0), channel=3),  # channel 3 has no root
    }

    async def body(f: Fleet) -> None:
        with pytest.raises(CommandFailed, match="cannot merge channel 0 into itself"):
            await f.gs.merge(0, 0)
        with pytest.raises(CommandFailed, match="channel 3: no root heard"):
            await f.gs.merge(0, 3)
        with pytest.raises(CommandFailed, match="channel 7 is not heard"):
            await f.gs.merge(7, 0)
        await asyncio.sleep(DELIVER_S)
        assert f.received == [] and f.logged == []

    run(drones, body)


# --- broadcast, send, log ----------------------------------------------------------------


def test_broadcast_all_reaches_drones_known_only_by_their_token():
    drones = {
        0: Drone((100.0, 100.0), role=Role.ROOT),
        1: Drone((150.0, 100.0)),
        2: Drone((200.0, 100.0), publish=False),  # never published a state
        3: Drone((250.0, 100.0)),  # published once, then goes quiet (below)
    }

    async def body(f: Fleet) -> None:
        f.drones[3].publish = False
        f.shift[0] = CONFIG.gossip.neighbour_timeout_s + 0.5  # 3's state is now stale
        await f.publish()
        assert sorted(s.id for s in f.gs.states()) == [0, 1]
        assert f.gs.targets(0) == [0, 1]
        assert f.gs.targets(None) == [0, 1, 2, 3]
        out = await f.gs.broadcast(Action.HOLD, None)
        assert out.ok and sorted(out.acks) == [0, 1, 2, 3]
        assert sorted(n for n, c in f.received if c.action is Action.HOLD) == [0, 1, 2, 3]
        f.received.clear()
        out = await f.gs.broadcast(Action.RESUME, 0)  # a channel: only drones heard on it
        assert sorted(out.acks) == [0, 1]
        with pytest.raises(CommandFailed, match="no drone of channel 6 is heard"):
            await f.gs.broadcast(Action.LAND, 6)

    run(drones, body)


def test_send_logs_each_command_and_its_ack():
    drones = {
        0: Drone((100.0, 100.0), role=Role.ROOT, script={Action.LAND: [REFUSE]}),
        1: Drone((150.0, 100.0), script={Action.RTL: [SILENT, SILENT]}),
    }

    async def body(f: Fleet) -> None:
        sent = [
            (await f.gs.send(0, Action.TAKEOFF), 0, Action.TAKEOFF),
            (await f.gs.send(0, Action.LAND), 0, Action.LAND),
            (await f.gs.send(1, Action.RTL), 1, Action.RTL),
        ]
        await asyncio.sleep(DELIVER_S)
        assert [a.ok for a, _, _ in sent] == [True, False, False]
        assert sent[1][0].reason == "scripted refusal"
        assert sent[2][0].reason.startswith("ground station: no answer")
        cmds = [m for m in f.logged if isinstance(m, Command)]
        acks = [m for m in f.logged if isinstance(m, Ack)]
        assert len(cmds) == 3 and len(acks) == 3  # the retry is not logged twice
        for (ack, target, action), cmd, logged_ack in zip(sent, cmds, acks, strict=True):
            assert (cmd.target, cmd.action) == (target, action)
            assert logged_ack == ack and logged_ack.command_id == cmd.id
        assert f.logged.index(cmds[0]) < f.logged.index(acks[0])

    run(drones, body)


# --- rotating the ground station's key ------------------------------------------------------
def kept_by(nodes: dict[int, GossipNode], fail: dict[int, int] | None = None) -> dict[int, list]:
    """Each drone's kept keys (what its launcher writes to fleet.command_key_file);
    ``fail``: the drone's keeping fails from that call on (a full or read-only disk)."""
    kept: dict[int, list] = {i: [] for i in nodes}
    for i, node in nodes.items():

        def keep(key, i=i) -> None:
            if len(kept[i]) >= (fail or {}).get(i, 99):
                raise OSError(28, "No space left on device")
            kept[i].append(key.key_id)

        node.hub.keep_command_key = keep
    return kept


def test_a_rotated_key_commands_every_drone_and_the_old_one_no_longer_does():
    drones = {i: Drone((100.0 + 50 * i, 100.0)) for i in range(3)}

    async def body(f: Fleet) -> None:
        kept, new = kept_by(f.nodes), CommandKey.generate()
        out = await f.gs.rotate_key(GCS, new)
        assert out.ok and sorted(out.acks) == [0, 1, 2], out
        assert kept == {i: [new.key_id] for i in range(3)}
        assert (await f.gs.broadcast(Action.HOLD, None)).ok  # signed by the new key now
        f.gs.node.sign_commands_with(GCS)  # a station, or a thief, with the old key
        refused = await f.gs.broadcast(Action.LAND, None)
        assert {a.reason for a in refused.acks.values()} == {"wrong key"}
        assert [c.action for _, c in f.received] == [Action.HOLD] * 3

    run(drones, body)


def test_a_drone_that_cannot_keep_the_new_key_puts_every_drone_back_on_the_old_one():
    drones = {i: Drone((100.0 + 50 * i, 100.0)) for i in range(3)}

    async def body(f: Fleet) -> None:
        kept, new = kept_by(f.nodes, fail={2: 0}), CommandKey.generate()
        with pytest.raises(CommandFailed, match=r"rolled back: drones \[2\].*No space left"):
            await f.gs.rotate_key(GCS, new)
        assert kept == {0: [new.key_id, GCS.key_id], 1: [new.key_id, GCS.key_id], 2: []}
        assert (await f.gs.broadcast(Action.HOLD, None)).ok  # the old key commands them all

    run(drones, body)


def test_a_rollback_that_does_not_reach_a_drone_is_reported_with_that_drone():
    drones = {i: Drone((100.0 + 50 * i, 100.0)) for i in range(3)}

    async def body(f: Fleet) -> None:
        # drone 0 takes the new key and then cannot keep the old one back; drone 2 refuses
        kept_by(f.nodes, fail={0: 1, 2: 0})
        with pytest.raises(RotationIncomplete, match=r"drones \[0\] hold the new key"):
            await f.gs.rotate_key(GCS, CommandKey.generate())

    run(drones, body)


def test_agents_sharing_one_hub_take_the_new_key_once_asked_again():
    """``launch`` runs many agents on one hub: the first rotation it takes changes the
    key for all of them, so the others' copies (signed by the old one) come back "wrong
    key"; asked again with the new key, they answer ok."""

    async def main() -> None:
        bus = MemoryBus()
        ground = GossipNode(MemoryTransport(bus), CONFIG.gossip, KEY, commands=GCS)
        hub = GossipHub(MemoryTransport(bus), DRONE_GOSSIP, KEY, commands=DRONES)
        agents = [GossipNode.on(hub, i) for i in range(3)]
        for node in (ground, *agents):
            await node.start()
        await asyncio.sleep(DELIVER_S)
        gs, new = GroundStation(ground, CONFIG), CommandKey.generate()
        try:
            out = await gs.rotate_key(GCS, new)
            assert out.ok and sorted(out.acks) == [0, 1, 2], out
            assert (
                hub.command_verifier is not None and hub.command_verifier.key.key_id == new.key_id
            )
        finally:
            for node in (*agents, ground):
                await node.close()

    virtual_time.run(main())
