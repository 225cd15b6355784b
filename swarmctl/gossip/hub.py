"""What one process hears of the fleet: one transport, each message verified and decoded once.

A companion computer runs one agent and one hub. ``swarmctl launch`` runs many agents in
one process; they share one hub, so a state put by any drone is verified, decoded and
filed once per process, not once per agent (at 100 agents that was 50,000 decodes a
second under one GIL). Every agent still has its own identity on the wire: its key
expressions, liveliness token and command queryable (``GossipNode``). Nothing that arrives
from the network can raise out of here: bad input is dropped, counted and logged at most
once per ``LOG_EVERY_S`` per reason.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import Protocol

from swarmctl.gossip.keys import Cell, Keys
from swarmctl.gossip.messages import (
    Ack,
    Command,
    ControlTrace,
    Detection,
    Message,
    NodeState,
    RootBeacon,
    decode,
    encode,
    sane,
)
from swarmctl.gossip.security import (
    CommandKey,
    CommandSigner,
    CommandVerifier,
    FleetKey,
    Rejected,
    Signer,
    Verifier,
)
from swarmctl.gossip.settings import GossipSettings
from swarmctl.gossip.transport import Handle, Transport

_log = logging.getLogger(__name__)
LOG_EVERY_S = 10.0


class GossipError(Exception):
    """A gossip operation that could not be done."""


class Member(Protocol):
    """A node of this process, as the hub knows it (``GossipNode``): its id, whether it
    needs every state or only its cells', and which state sequence numbers it sent."""

    @property
    def node_id(self) -> int | None: ...

    @property
    def sharded(self) -> bool: ...

    def sent(self, seq: int) -> bool: ...


class GossipHub:
    def __init__(
        self,
        transport: Transport,
        settings: GossipSettings,
        key: FleetKey | None,
        clock: Callable[[], float] = time.time,
        fleet_size: int = 1,
        commands: CommandKey | None = None,
    ) -> None:
        """``key``: the fleet's (states, beacons, detections, Acks); ``commands``: the
        ground station's command key, its private half on a ground station (it signs
        commands), its public half on a drone (it verifies them)."""
        self.transport, self.settings, self.clock = transport, settings, clock
        self.fleet_size = fleet_size
        self.keys = Keys(settings.fleet, settings.cell_m)
        window = settings.timestamp_window_s
        self.signer = Signer(key, clock) if key else None
        self.verifier = Verifier(key, clock, window) if key else None
        can_sign = commands is not None and commands.private is not None
        self.command_signer = CommandSigner(commands, clock) if can_sign else None
        self.command_verifier = CommandVerifier(commands, clock, window) if commands else None
        # a drone keeps a rotated ground-station key where it found the old one (the agent
        # launcher sets this: the config's fleet.command_key_file)
        self.keep_command_key: Callable[[CommandKey], None] | None = None
        self.states: dict[int, tuple[float, NodeState]] = {}  # id -> (heard at, state)
        self._beacons: dict[int, tuple[float, RootBeacon]] = {}  # channel -> ...
        self.alive: set[int] = set()
        self._nodes: dict[int | None, Member] = {}  # the nodes of this process
        self.duplicates: set[int] = set()  # local ids another node announces too
        self._handles: list[Handle] = []
        self._all_states: Handle | None = None
        self._cells: dict[Cell, tuple[Handle, int]] = {}  # subscribed cell -> (handle, users)
        self._started = self._closed = False
        self.detection_listeners: list[Callable[[Detection], None]] = []
        self.trace_listeners: list[Callable[[ControlTrace], None]] = []
        self.log_listeners: list[Callable[[Command | Ack], None]] = []
        self.state_listeners: list[Callable[[NodeState], None]] = []
        self.beacon_listeners: list[Callable[[RootBeacon], None]] = []
        self._last_log: dict[str, float] = {}
        self.counters: Counter[str] = Counter()

    # --- lifecycle ---------------------------------------------------------------------
    def attach(self, node: Member) -> None:
        if self._closed:
            raise GossipError("the gossip hub is closed")
        if node.node_id in self._nodes:
            raise GossipError(f"node {node.node_id} is already on this hub")
        self._nodes[node.node_id] = node

    def start(self, node: Member) -> None:
        """Subscribe to what ``node`` needs; the process's common subscriptions once."""
        t, k = self.transport, self.keys
        if not self._started:
            self._started = True
            self._handles.append(t.subscribe(k.all_roots, self._on_beacon))
            self._handles.append(t.subscribe(k.all_detections, self._on_detection))
            self._handles.append(t.watch_tokens(k.all_alive, self._on_token))
        if not node.sharded and self._all_states is None:
            self._all_states = t.subscribe(k.all_states, self._on_state)

    async def detach(self, node: Member) -> None:
        """``node`` left; with the last one the hub closes its transport."""
        if self._nodes.get(node.node_id) is node:
            del self._nodes[node.node_id]
            if node.node_id is not None:
                self.duplicates.discard(node.node_id)
        if not self._nodes:
            await self.close()

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        extra = [] if self._all_states is None else [self._all_states]
        for handle in [*(h for h, _ in self._cells.values()), *extra, *reversed(self._handles)]:
            handle.undeclare()
        self._cells.clear()
        self._handles.clear()
        self._all_states = None
        await self.transport.close()

    def use_cells(self, add: set[Cell], drop: set[Cell]) -> None:
        """A sharded node moved: subscribe to the cells it now needs first, then let go of
        the ones nobody on this hub needs any more (so no state is missed in between)."""
        if self._closed:  # everything went with the session
            return
        for cell in add:
            handle, users = self._cells.get(cell, (None, 0))
            if handle is None:
                handle = self.transport.subscribe(self.keys.states_in(cell), self._on_state)
            self._cells[cell] = (handle, users + 1)
        for cell in drop:
            handle, users = self._cells[cell]
            if users > 1:
                self._cells[cell] = (handle, users - 1)
            else:
                del self._cells[cell]
                handle.undeclare()

    def subscribe_once(self, keyexpr: str, listeners: list, deliver: Callable) -> None:
        """Subscribe ``deliver`` to ``keyexpr`` the first time anyone listens."""
        if not listeners:
            self._handles.append(self.transport.subscribe(keyexpr, deliver))

    # --- what we know ------------------------------------------------------------------
    def fresh_states(self) -> list[NodeState]:
        """States heard within neighbour_timeout_s (older ones are forgotten here)."""
        horizon = self.clock() - self.settings.neighbour_timeout_s
        stale = [n for n, (heard, _) in self.states.items() if heard < horizon]
        for node in stale:
            del self.states[node]
        return [s for _, s in self.states.values()]

    def beacon_entry(self, channel: int) -> tuple[float, RootBeacon] | None:
        entry = self._beacons.get(channel)
        if entry is None or entry[0] < self.clock() - self.settings.neighbour_timeout_s:
            return None
        return entry

    # --- receiving ---------------------------------------------------------------------
    def rotate_command_key(self, new: CommandKey) -> None:
        """The ground station's new public key, its rotation verified: kept first (a
        restart must verify with it too), then used for every node of this process."""
        if self.command_verifier is None:
            raise GossipError("no ground-station key to rotate")
        if self.keep_command_key is not None:
            self.keep_command_key(new.verifying())
        self.command_verifier.key = new.verifying()

    def seal(self, body: bytes, always: bool = False) -> bytes:
        """``body`` signed with the fleet key (states and detections only when
        ``sign_states``; beacons, which move the swarm, ``always``)."""
        if always or self.settings.sign_states:
            if self.signer is None:
                raise GossipError("sign_states is on but no fleet key is configured")
            return self.signer.seal(body)
        return body

    def seal_ack(self, ack: Ack) -> bytes:
        body = encode(ack)
        return self.signer.seal(body) if self.signer else body

    def refuse(self, reason: str, where: str) -> None:
        self.counters[f"refused {reason}"] += 1
        now = self.clock()
        if now - self._last_log.get(reason, -LOG_EVERY_S) >= LOG_EVERY_S:
            self._last_log[reason] = now
            total = self.counters[f"refused {reason}"]
            _log.warning("refused %s message on %s (%d so far)", reason, where, total)

    def open(self, key: str, payload: bytes, signed: bool) -> Message | None:
        """The message in ``payload``, verified if ``signed``; None (counted) if it is not
        one we can take."""
        if signed:
            if self.verifier is None:
                self.refuse("unverifiable (no fleet key)", key)
                return None
            try:
                payload = self.verifier.open(payload)
            except Rejected as r:
                self.refuse(r.reason, key)
                return None
        msg = decode(payload)
        if msg is None:
            self.refuse("malformed", key)
        elif not sane(msg):  # well-formed, even signed, but values no drone could mean
            self.refuse("hostile", key)
            return None
        return msg

    def _keyed(
        self, key: str, payload: bytes, kind: type, field: str, signed: bool | None = None
    ) -> Message | None:
        """The message if it is a ``kind`` whose ``field`` is the id its key ends with
        (``signed``: checked against the fleet key; None: as ``sign_states`` says)."""
        signed = self.settings.sign_states if signed is None else signed
        msg = self.open(key, payload, signed)
        if msg is not None and (
            not isinstance(msg, kind) or Keys.last_int(key) != getattr(msg, field)
        ):
            self.refuse("mismatched", key)
            return None
        return msg

    def _on_state(self, key: str, payload: bytes) -> None:
        msg = self._keyed(key, payload, NodeState, "id")
        if not isinstance(msg, NodeState):
            return
        mine = self._nodes.get(msg.id)
        if mine is not None and not mine.sent(msg.seq):  # a second node with a local id
            self.duplicates.add(msg.id)
            self.refuse("duplicate id", key)
            return
        old = self.states.get(msg.id)
        if old is not None and (msg.t, msg.seq) <= (old[1].t, old[1].seq):
            self.counters["old state"] += 1
            return
        self.states[msg.id] = (self.clock(), msg)
        self.counters["states"] += 1
        for listener in self.state_listeners:
            listener(msg)

    def _on_beacon(self, key: str, payload: bytes) -> None:
        msg = self._keyed(key, payload, RootBeacon, "channel", signed=True)  # always signed
        if not isinstance(msg, RootBeacon):
            return
        for listener in self.beacon_listeners:  # every verified beacon, also losing ones
            listener(msg)
        # per channel the best claim wins: higher epoch, then the lower root id (two nodes
        # that both elected themselves), then the newer beacon; a stale entry always yields
        now, old = self.clock(), self._beacons.get(msg.channel)
        fresh = old is not None and old[0] >= now - self.settings.neighbour_timeout_s
        if fresh and (msg.epoch, -msg.root, msg.t) <= (old[1].epoch, -old[1].root, old[1].t):
            self.counters["old beacon"] += 1
            return
        self._beacons[msg.channel] = (now, msg)

    def _on_detection(self, key: str, payload: bytes) -> None:
        self._dispatch(key, payload, Detection, self.detection_listeners, "node")

    def on_trace(self, key: str, payload: bytes) -> None:
        self._dispatch(key, payload, ControlTrace, self.trace_listeners, "node")

    def on_log(self, key: str, payload: bytes) -> None:
        self._dispatch(key, payload, (Command, Ack), self.log_listeners)

    def _dispatch(
        self, key: str, payload: bytes, kind: type | tuple, listeners: list, field: str = ""
    ) -> None:
        """To ``listeners`` if it is a ``kind`` (and its ``field`` is the id its key ends
        with: node 3's detection on node 2's key is refused)."""
        if field:
            msg = self._keyed(key, payload, kind, field)
        else:
            msg = self.open(key, payload, self.settings.sign_states)
            if msg is not None and not isinstance(msg, kind):
                self.refuse("mismatched", key)
                return
        if msg is not None:
            for listener in listeners:
                listener(msg)

    def _on_token(self, key: str, alive: bool) -> None:
        node = Keys.last_int(key)
        if node is None:
            return
        if alive:
            self.alive.add(node)
        else:  # its session ended: gone now, not after neighbour_timeout_s
            self.alive.discard(node)
            self.states.pop(node, None)
