"""Gossip faults on purpose: a transport that loses messages or cuts links between drones.

For fault drills, the partition tests and ``benchmarks/faults.py``. ``FaultyTransport``
wraps any ``Transport`` (one per drone, so each radio loses its own share) and drops what
reaches it as ``GossipFaults`` says *now*: a drill changes the faults mid-flight. Losses
are on the receiving side (a publish still reaches the others' wrappers), with a seeded
RNG per wrapper; a command query that is lost gets no reply (the sender times out), as a
command lost on the radio would, and so does one whose answer is lost (after the drone
acted on it: the sender's retry with the same id must not make it act twice). Liveliness
is left alone: Zenoh keeps it per session. ``wall`` cuts a fleet in two halves by where
the drones fly.
"""

from __future__ import annotations

import random
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from swarmctl.gossip.messages import Message, NodeState, RootBeacon, decode
from swarmctl.gossip.security import unverified_body
from swarmctl.gossip.transport import Deliver, Handle, Serve, Transport, Wrapper

# (receiving node or None, key, the message if it decodes): True drops the delivery
Cut = Callable[[int | None, str, Message | None], bool]


@dataclass
class GossipFaults:
    """What every wrapper sharing this object does to deliveries (changed at will)."""

    loss: float = 0.0  # probability that one delivery (or one command query) is lost
    cut: Cut | None = None
    counters: Counter[str] = field(default_factory=Counter)


def wall(x0: float, centres: Mapping[int, tuple[float, float]]) -> Cut:
    """A partition along x = x0, as if the two halves were out of each other's radio
    range: the drones whose circle centres (``centres``, when the wall goes up) are on
    opposite sides hear none of each other's states or beacons, wherever they fly after
    (a half re-forming around its own root may spread past x0: a partition does not mend
    by drifting, only by lifting the cut). Other messages and unknown drones pass."""
    east = {node: c[0] >= x0 for node, c in centres.items()}

    def cut(receiver: int | None, key: str, msg: Message | None) -> bool:
        if isinstance(msg, NodeState):
            sender = msg.id
        elif isinstance(msg, RootBeacon):
            sender = msg.root
        else:
            return False
        here, there = east.get(receiver) if receiver is not None else None, east.get(sender)
        return here is not None and there is not None and here != there

    return cut


def middle_gap(xs: Sequence[float]) -> float:
    """Where a wall cuts a fleet in two halves: x through the widest gap between the
    centres near the middle (so that no drone's circle straddles it)."""
    x = sorted(xs)
    middle = range(max(0, len(x) // 2 - 3), min(len(x) - 1, len(x) // 2 + 3))
    i = max(middle, key=lambda k: x[k + 1] - x[k])
    return (x[i] + x[i + 1]) / 2


def peek(payload: bytes) -> Message | None:
    """The message in a payload, signed or not (unverified: only to decide a drop)."""
    msg = decode(payload)
    if msg is None:
        body = unverified_body(payload)
        msg = decode(body) if body is not None else None
    return msg


class FaultyTransport(Wrapper):
    """``inner`` with ``faults`` applied to what this session receives."""

    def __init__(
        self, inner: Transport, faults: GossipFaults, node: int | None = None, seed: int = 0
    ) -> None:
        super().__init__(inner)
        self.faults, self.node = faults, node
        self._rng = random.Random(seed if node is None else seed * 1_000_003 + node)

    def _dropped(self, key: str, payload: bytes) -> bool:
        f = self.faults
        if f.loss > 0.0 and self._rng.random() < f.loss:
            f.counters["lost"] += 1
            return True
        if f.cut is not None and f.cut(self.node, key, peek(payload)):
            f.counters["cut"] += 1
            return True
        return False

    def subscribe(self, keyexpr: str, deliver: Deliver) -> Handle:
        def arrive(key: str, payload: bytes) -> None:
            if not self._dropped(key, payload):
                deliver(key, payload)

        return self.inner.subscribe(keyexpr, arrive)

    def serve(self, key: str, serve: Serve) -> Handle:
        def arrive(key: str, payload: bytes, reply: Callable[[bytes], None]) -> None:
            if self._dropped(key, payload):
                return

            def answer(data: bytes) -> None:  # the answer crosses the same radio back
                if self.faults.loss > 0.0 and self._rng.random() < self.faults.loss:
                    self.faults.counters["lost answers"] += 1
                    return
                reply(data)

            serve(key, payload, answer)

        return self.inner.serve(key, arrive)
