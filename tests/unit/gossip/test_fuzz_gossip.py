"""Bad input at every gossip door (issue 16): whatever arrives, nothing raises into a
transport callback, nothing bad reaches a table or a listener, every message is counted.

Three real hubs on one MemoryBus hear every key the agents subscribe to: ``signed`` (all
states, signatures on), ``sharded`` (the 3 x 3 cells around (0, 0)) and ``unsigned``
(``sign_states: false``: states are taken unverified, so hostile values meet the decoder
with no signature in front). The signed hub also hears traces and the GCS log and serves
commands. Inputs: random bytes and random MessagePack (raw and signed); truncated and
bit-flipped copies of valid signed messages; well-formed messages, signed with the fleet
key, holding values no drone could mean; plausible oddities that must still be taken.
Replaces test_node_fuzz.py (random bytes at three keys only).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import Counter
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field

import msgspec
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmctl.gossip.hub import GossipHub
from swarmctl.gossip.keys import Keys
from swarmctl.gossip.messages import Ack, Command, NodeState, decode, sane
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import Verifier
from swarmctl.gossip.settings import GossipSettings
from swarmctl.gossip.transport import MemoryBus, MemoryTransport
from tests.fuzz_support import (
    BAD,
    BUILD,
    KEY,
    ODD,
    command_sealed,
    encode_raw,
    increase,
    key_id,
    record,
    report,
    sealed,
    state,
)
from tests.keys import DRONES

FUZZ = settings(max_examples=100, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
SETTINGS = {
    "signed": GossipSettings(fleet="fuzz", sharding="off"),
    "sharded": GossipSettings(fleet="fuzz", sharding="on"),
    "unsigned": GossipSettings(fleet="fuzz", sharding="off", sign_states=False),
}
K = Keys("fuzz", 200.0)
# door -> (its key for a message's id, the hubs that hear it)
DOORS: dict[str, tuple[Callable[[int], str], tuple[str, ...]]] = {
    "state": (lambda n: K.state((0, 0), n), ("signed", "sharded", "unsigned")),
    "beacon": (K.root, ("signed", "sharded", "unsigned")),
    "detection": (K.detect, ("signed", "sharded", "unsigned")),
    "trace": (K.trace, ("signed",)),
    "ack": (lambda _: K.gcs_log, ("signed",)),  # the log carries Commands and Acks
}
CONTENT = ("refused malformed", "refused hostile", "refused mismatched")


def valid_tail(tail: str) -> bool:
    """A key chunk zenoh takes that is not one of the real nodes' own token names."""
    try:
        zenoh.KeyExpr(f"{K.base}/alive/{tail}")
    except Exception:  # zenoh's own error type: not a key expression
        return False
    return tail not in ("1", "5", "7")


@pytest.fixture(scope="module", autouse=True)
def _totals():
    yield
    print("\n" + report("gossip"))


@dataclass
class Doors:
    """The hubs, what their listeners and command handler got, and any callback error."""

    stranger: MemoryTransport
    hubs: dict[str, GossipHub]
    heard: dict[str, list[object]] = field(default_factory=dict)
    commanded: list[Command] = field(default_factory=list)
    errors: list[dict] = field(default_factory=list)

    def counters(self) -> dict[str, Counter[str]]:
        return {name: Counter(hub.counters) for name, hub in self.hubs.items()}

    async def put(self, key: str, payload: bytes) -> None:
        self.stranger.put(key, payload)
        await asyncio.sleep(0)  # the deliveries run

    async def ask(self, node: int, payload: bytes) -> Ack:
        """A query at node's command door; its one answer, verified and decoded."""
        replies = await self.stranger.query(K.cmd(node), payload, 1.0)
        assert len(replies) == 1, replies
        answer = decode(Verifier(KEY, time.time).open(replies[0]))
        assert isinstance(answer, Ack), answer
        return answer


@contextlib.asynccontextmanager
async def doors() -> AsyncIterator[Doors]:
    loop = asyncio.get_running_loop()
    bus = MemoryBus()
    nodes = {name: GossipNode(MemoryTransport(bus), s, KEY, node_id=i, commands=DRONES)
             for i, (name, s) in zip((1, 5, 7), SETTINGS.items(), strict=True)}  # fmt: skip
    d = Doors(MemoryTransport(bus), {name: n.hub for name, n in nodes.items()})
    loop.set_exception_handler(lambda _loop, context: d.errors.append(context))
    for name, node in nodes.items():
        await node.start((0.0, 0.0))
        d.heard[name] = heard = []
        node.on_state(heard.append)
        node.on_beacon(heard.append)
        node.on_detection(heard.append)
    nodes["signed"].on_trace(d.heard["signed"].append)
    nodes["signed"].on_log(d.heard["signed"].append)

    async def handler(cmd: Command) -> Ack:
        d.commanded.append(cmd)
        return Ack(cmd.id, 1, True, "done")

    nodes["signed"].serve_commands(handler)
    try:
        yield d
        await asyncio.sleep(0)
        assert d.errors == [], d.errors  # nothing escaped into a transport callback
    finally:
        for node in nodes.values():
            await node.close()


def run(test: Callable[[Doors], Awaitable[None]]) -> None:
    async def main() -> None:
        async with doors() as d:
            await test(d)

    asyncio.run(main())


def refused(before: dict[str, Counter[str]], after: dict[str, Counter[str]], hub: str) -> int:
    return sum(v for k, v in increase(before[hub], after[hub]).items() if k.startswith("refused"))


def tally(door: str, inputs: int, before: dict, after: dict) -> None:
    counts: Counter[str] = Counter(inputs=inputs)
    for hub in after:
        counts.update({f"{hub}: {k}": v for k, v in increase(before[hub], after[hub]).items()})
    record(door, counts)


# --- random bytes and random MessagePack --------------------------------------------------
_scalars = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
            | st.text(max_size=8))  # fmt: skip
_packable = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=6), max_leaves=20)
_TAGS = ["state.2", "beacon.1", "cmd.1", "detect.1", "trace.1", "ack.1", "sig.1"]
_tagged = st.tuples(st.sampled_from(_TAGS), st.lists(_packable, max_size=16)).map(
    lambda t: [t[0], *t[1]]
)
# random MessagePack that is not by chance a valid message (those have tests of their own)
garbage = st.binary(max_size=300) | (_packable | _tagged).map(msgspec.msgpack.encode).filter(
    lambda data: decode(data) is None
)


@FUZZ
@given(st.lists(garbage, min_size=1, max_size=6))
def test_random_bytes_at_every_door_are_refused_and_counted(payloads):
    async def test(d: Doors) -> None:
        before = d.counters()
        for data in payloads:
            # raw, and signed afresh for each door (commands with the ground station's key)
            for seal, command_seal in ((bytes, bytes), (sealed, command_sealed)):
                for key, _ in DOORS.values():
                    await d.put(key(2), seal(data))
                for node in (1, 5):
                    answer = await d.ask(node, command_seal(data))
                    assert not answer.ok and answer.command_id == ""
                await d.put(K.alive(2), seal(data))  # a payload on a token key: ignored
        after = d.counters()
        for hub, got in d.heard.items():
            assert got == [], (hub, got)
            deliveries = sum(hub in hubs for _, hubs in DOORS.values()) * 2 * len(payloads)
            queries = 2 * len(payloads) if hub in ("signed", "sharded") else 0
            assert refused(before, after, hub) == deliveries + queries, increase(
                before[hub], after[hub]
            )
        assert d.commanded == []
        tally("gossip random bytes", 2 * len(payloads) * (len(DOORS) + 3), before, after)

    run(test)


@FUZZ
@given(st.lists(st.text(min_size=1, max_size=12).filter(valid_tail), max_size=6))
def test_any_liveliness_token_name_is_harmless(tails):
    """A token's key is the input: '²' is a digit to str.isdigit and not to int(), 5000
    digits are too many for int(), '007' withdrawn must not take node 7 with it."""
    tails = [*tails, "²", "٣", "9" * 5000, "-1", "007", "05", "2147483648"]

    async def test(d: Doors) -> None:
        handles = [d.stranger.declare_token(f"{K.base}/alive/{tail}") for tail in tails]
        await asyncio.sleep(0)
        for hub in d.hubs.values():
            assert all(isinstance(n, int) and 0 <= n < 10**10 for n in hub.alive), hub.alive
            assert {1, 5, 7} <= hub.alive  # the real nodes still are
        for handle in handles:
            handle.undeclare()
        await asyncio.sleep(0)
        alive = [hub.alive for hub in d.hubs.values()]
        assert all(a == {1, 5, 7} for a in alive), alive
        record("gossip liveliness tokens", {"inputs": len(tails)})

    run(test)


# --- damaged copies of valid signed messages -----------------------------------------------
@st.composite
def damaged(draw: st.DrawFn) -> tuple[str, bytes, bytes]:
    """(kind, valid signed copy, its truncated and/or bit-flipped damage)."""
    kind = draw(st.sampled_from([*DOORS, "command"]))
    seal = command_sealed if kind == "command" else sealed
    good = seal(encode_raw(BUILD[kind](1 if kind == "command" else 2)))
    data = bytearray(good)
    how = draw(st.sampled_from(["flip", "truncate", "both"]))
    for _ in range(draw(st.integers(1, 3)) if how != "truncate" else 0):
        i = draw(st.integers(0, len(data) - 1))
        data[i] ^= 1 << draw(st.integers(0, 7))
    cut = draw(st.integers(0, len(data) - 1)) if how != "flip" else len(data)
    bad = bytes(data[:cut])
    if bad == good:  # nothing damaged: flip the last bit
        bad = good[:-1] + bytes([good[-1] ^ 1])
    return kind, good, bad


@FUZZ
@given(st.lists(damaged(), min_size=1, max_size=8))
def test_truncated_and_bit_flipped_signed_messages_are_refused(copies):
    async def test(d: Doors) -> None:
        before = d.counters()
        for kind, _, bad in copies:
            if kind == "command":
                answer = await d.ask(1, bad)
                assert not answer.ok and answer.reason, answer
            else:
                await d.put(DOORS[kind][0](2), bad)
        after = d.counters()
        assert d.commanded == [] and all(got == [] for got in d.heard.values()), d.heard
        for hub in d.hubs:
            hearing = sum(hub == "signed" if kind == "command" else hub in DOORS[kind][1]
                          for kind, _, _ in copies)  # fmt: skip
            assert refused(before, after, hub) == hearing, increase(before[hub], after[hub])
        # the undamaged copies are still good: the doors were not broken by the damage
        for kind, good, _ in copies[:1]:
            if kind == "command":
                assert (await d.ask(1, good)).ok
            else:
                await d.put(DOORS[kind][0](2), good)
                assert d.heard["signed"], kind
        tally("gossip damaged signed copies", len(copies), before, after)

    run(test)


# --- well-formed, correctly signed, hostile values -----------------------------------------
@st.composite
def hostile(draw: st.DrawFn) -> tuple[str, list[object]]:
    """A message of one kind with 1 to 3 of its fields replaced by values from BAD, or with
    its tag or its length wrong."""
    kind = draw(st.sampled_from(list(BAD)))
    how = draw(st.sampled_from(["fields", "fields", "fields", "tag", "short", "long"]))
    fields = BUILD[kind]()
    if how == "tag":
        fields[0] = draw(st.sampled_from(["state.1", "state.3", "State.2", "beacon.2", "", 2]))
    elif how == "short":
        fields = fields[: draw(st.integers(0, 3))]  # fewer than any kind needs
    elif how == "long":
        fields = [*fields, draw(_scalars)]
    else:
        names = draw(st.lists(st.sampled_from(list(BAD[kind])), min_size=1, max_size=3,
                              unique=True))  # fmt: skip
        fields = BUILD[kind](**{n: draw(st.sampled_from(BAD[kind][n])) for n in names})
    return kind, fields


async def send(d: Doors, kind: str, fields: list[object], key_node: int | None = None
               ) -> Ack | None:  # fmt: skip
    """Signed at its door (and raw, for the unsigned hub); a command: its answer."""
    body = encode_raw(fields)
    if kind == "command":
        return await d.ask(1, command_sealed(body))
    node = key_id(kind, fields) if key_node is None else key_node
    key = DOORS[kind][0](node)
    await d.put(key, sealed(body))
    await d.put(key, body)
    return None


@FUZZ
@given(st.lists(hostile(), min_size=1, max_size=8))
def test_signed_hostile_values_are_refused_and_counted(messages):
    async def test(d: Doors) -> None:
        before = d.counters()
        for kind, fields in messages:
            answer = await send(d, kind, fields)
            if answer is not None:
                assert not answer.ok, (fields, answer)
                assert answer.reason in ("malformed command", "hostile values in command")
        after = d.counters()
        assert d.commanded == [], d.commanded
        for hub, got in d.heard.items():
            assert got == [], (hub, got)
            up = increase(before[hub], after[hub])
            mine = [k for k, _ in messages if k != "command" and hub in DOORS[k][1]]
            # each message twice (signed, raw): once refused for what it says, once unsigned
            # (signed hubs) or not a message at all (the unsigned hub: an envelope)
            assert sum(up[c] for c in CONTENT) >= len(mine), up
            queries = sum(k == "command" for k, _ in messages) * (hub == "signed")
            assert refused(before, after, hub) == 2 * len(mine) + queries, up
        assert not any(hub.states or hub._beacons for hub in d.hubs.values())
        tally("gossip hostile values", len(messages), before, after)

    run(test)


def test_every_bad_value_of_every_field_is_refused():
    """The enumeration of BAD once each, so no value is left to chance."""
    sent = 0

    async def test(d: Doors) -> None:
        nonlocal sent
        before = d.counters()
        for kind, fields in BAD.items():
            for name, values in fields.items():
                for value in values:
                    answer = await send(d, kind, BUILD[kind](**{name: value}))
                    assert answer is None or not answer.ok, (kind, name, value, answer)
                    assert all(got == [] for got in d.heard.values()), (kind, name, value)
                    sent += 1
        assert d.commanded == []
        tally("gossip hostile values (every field once)", sent, before, d.counters())

    run(test)
    assert sent > 200


def test_a_key_naming_another_node_is_refused_as_mismatched():
    async def test(d: Doors) -> None:
        before = d.counters()
        for kind in ("state", "beacon", "detection", "trace"):
            await send(d, kind, BUILD[kind](3), key_node=2)  # the message says 3
        await send(d, "beacon", state(2), key_node=2)  # a state at a beacon's door
        answer = await d.ask(1, command_sealed(encode_raw(BUILD["command"](2))))  # for node 2
        assert not answer.ok and "for node 2" in answer.reason
        after = d.counters()
        for hub in d.hubs:
            up = increase(before[hub], after[hub])
            expected = {"signed": 6, "sharded": 4, "unsigned": 4}[hub]
            assert up["refused mismatched"] == expected, (hub, up)
        assert all(got == [] for got in d.heard.values())
        tally("gossip mismatched keys", 6, before, after)

    run(test)


@FUZZ
@given(st.dictionaries(st.sampled_from(list(ODD)), st.integers(0, 2), min_size=1))
def test_unusual_but_meaningful_values_are_taken(choice):
    """The bounds must never hide a real drone from its neighbours (separation needs it):
    negative or far positions, unknown mode and phase names, an unknown battery, new flag
    bits are all taken."""
    values = {name: ODD[name][i % len(ODD[name])] for name, i in choice.items()}

    async def test(d: Doors) -> None:
        before = d.counters()
        await send(d, "state", state(2, **values))
        for hub, got in d.heard.items():
            assert len(got) == 1 and isinstance(got[0], NodeState), (hub, values, got)
            assert sane(got[0]) and d.hubs[hub].states[2][1] == got[0]
        tally("gossip odd but meaningful", 1, before, d.counters())

    run(test)
