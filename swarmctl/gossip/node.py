"""The Gossip port: what one drone (or the ground station) knows of the others.

``GossipNode`` is one node's identity over any ``Transport`` (Zenoh or in-memory): it
publishes its own state and beacons, declares its liveliness token, and serves and sends
signed commands. What it hears comes from its process's ``GossipHub`` (a private one
unless several agents share it), which verifies and decodes each message once and keeps
the neighbour table that forgets stale or departed nodes.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Awaitable, Callable

from swarmctl.gossip.hub import GossipError, GossipHub
from swarmctl.gossip.keys import Cell
from swarmctl.gossip.messages import (
    Ack,
    Action,
    Command,
    ControlTrace,
    Detection,
    DetectionAck,
    NodeState,
    RootBeacon,
    decode,
    encode,
    sane,
)
from swarmctl.gossip.security import CommandKey, CommandSigner, FleetKey, Rejected
from swarmctl.gossip.settings import GossipSettings
from swarmctl.gossip.transport import Handle, Reply, Transport

_log = logging.getLogger(__name__)
CommandHandler = Callable[[Command], Awaitable[Ack]]
__all__ = ["CommandHandler", "GossipError", "GossipHub", "GossipNode", "NoAnswer"]


class NoAnswer(GossipError):
    """No valid Ack came back before the deadline."""


class GossipNode:
    def __init__(
        self,
        transport: Transport,
        settings: GossipSettings,
        key: FleetKey | None,
        node_id: int | None = None,
        clock: Callable[[], float] = time.time,
        fleet_size: int = 1,
        commands: CommandKey | None = None,
    ) -> None:
        """A node alone on ``transport`` (its own hub). ``node_id`` None: a ground station
        (hears everything, serves no commands). ``commands``: the ground station's command
        key (its private half to send commands, its public half to serve them)."""
        hub = GossipHub(transport, settings, key, clock, fleet_size, commands)
        self._attach(hub, node_id)

    @classmethod
    def on(cls, hub: GossipHub, node_id: int | None) -> GossipNode:
        """A node sharing ``hub`` (and its transport) with the other nodes of its process."""
        node = cls.__new__(cls)
        node._attach(hub, node_id)
        return node

    def _attach(self, hub: GossipHub, node_id: int | None) -> None:
        self._hub, self.node_id = hub, node_id
        self._transport, self._settings, self._clock = hub.transport, hub.settings, hub.clock
        self.keys = hub.keys
        self._sharded = node_id is not None and hub.settings.sharded(hub.fleet_size)
        self._token: Handle | None = None
        self._queryable: Handle | None = None
        self._subscriptions: list[Handle] = []  # this node's own (not the hub's shared ones)
        self._cells: set[Cell] = set()
        self._handler: CommandHandler | None = None
        self._answered: OrderedDict[str, Ack] = OrderedDict()  # command id -> its answer
        self._tasks: set[asyncio.Task[None]] = set()
        self._seq = 0
        self._sent: deque[int] = deque(maxlen=256)  # own recent state seqs (duplicate ids)
        hub.attach(self)

    # --- lifecycle ---------------------------------------------------------------------
    async def start(self, position: tuple[float, float] | None = None) -> None:
        self._hub.start(self)
        if self._sharded and position is not None:
            self.set_position(*position)
        if self.node_id is not None:
            self._queryable = self._transport.serve(self.keys.cmd(self.node_id), self._on_query)
            self.set_present(True)

    async def close(self) -> None:
        """Leave the fleet: token, queryable and cells go; the transport closes with the
        last node of its hub."""
        self.set_present(False)
        if self._queryable is not None:
            self._queryable.undeclare()
            self._queryable = None
        for handle in self._subscriptions:
            handle.undeclare()
        self._subscriptions.clear()
        self._hub.use_cells(set(), self._cells)
        self._cells.clear()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        await self._hub.detach(self)

    @property
    def sharded(self) -> bool:
        return self._sharded

    @property
    def duplicate_id(self) -> bool:
        """Another node announces this node's id (heard by the hub)."""
        return self.node_id in self._hub.duplicates

    @property
    def hub(self) -> GossipHub:
        return self._hub

    @property
    def counters(self) -> Counter[str]:
        """What the hub dropped or filed (shared by the nodes of one hub)."""
        return self._hub.counters

    def set_position(self, x: float, y: float) -> None:
        """Follow the drone: when it changes cell, hear its new 3 x 3 block (the new cells
        first, then drop the old ones, so no state is missed in between)."""
        if not self._sharded:
            return
        wanted = self.keys.block(self.keys.cell_of(x, y))
        if wanted != self._cells:
            self._hub.use_cells(wanted - self._cells, self._cells - wanted)
            self._cells = set(wanted)

    # --- publishing --------------------------------------------------------------------
    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def sent(self, seq: int) -> bool:
        """``seq`` is one of this node's recent states (an echo, not a namesake's)."""
        return seq in self._sent

    def publish_state(self, state: NodeState) -> None:
        self._sent.append(state.seq)
        self.set_position(*state.pos)
        key = self.keys.state(self.keys.cell_of(*state.pos), state.id)
        self._transport.put(key, self._hub.seal(encode(state)))

    def publish_beacon(self, beacon: RootBeacon) -> None:
        """Always signed: a beacon moves the network that follows it."""
        self._transport.put(
            self.keys.root(beacon.channel), self._hub.seal(encode(beacon), always=True)
        )

    def publish_detection(self, detection: Detection) -> None:
        self._transport.put(self.keys.detect(detection.node), self._hub.seal(encode(detection)))

    def publish_trace(self, trace: ControlTrace) -> None:
        self._transport.put(self.keys.trace(trace.node), self._hub.seal(encode(trace)))

    def set_present(self, present: bool) -> None:
        """Declare (or withdraw) this node's liveliness token: a drone whose autopilot is
        silent must not look alive to the others (SPEC 6)."""
        if self.node_id is None or present == (self._token is not None):
            return
        if present:
            self._token = self._transport.declare_token(self.keys.alive(self.node_id))
        else:
            self._token.undeclare()
            self._token = None

    # --- what we know ------------------------------------------------------------------
    def neighbours(self) -> list[NodeState]:
        """Fresh states of the other nodes (heard within neighbour_timeout_s, not gone);
        a sharded node's only from its 3 x 3 block of cells, as it would hear alone."""
        states = self._hub.fresh_states()
        if self._sharded:
            cells, cell_of = self._cells, self.keys.cell_of
            return [s for s in states if s.id != self.node_id and cell_of(*s.pos) in cells]
        return [s for s in states if s.id != self.node_id]

    def beacon(self, channel: int) -> RootBeacon | None:
        """The fresh root beacon of ``channel``, if any."""
        entry = self._hub.beacon_entry(channel)
        return entry[1] if entry else None

    def beacon_entry(self, channel: int) -> tuple[float, RootBeacon] | None:
        """(when it was heard, on this node's clock; the beacon), if fresh."""
        return self._hub.beacon_entry(channel)

    @property
    def signs(self) -> bool:
        """It holds the ground station's private key (it can sign commands)."""
        return self._hub.command_signer is not None

    def sign_commands_with(self, key: CommandKey) -> None:
        """Sign the commands sent from now on with ``key`` (a rotation's new one)."""
        self._hub.command_signer = CommandSigner(key, self._clock)

    @property
    def alive(self) -> frozenset[int]:
        """Nodes whose liveliness token is present (their session is up)."""
        return frozenset(self._hub.alive)

    def on_detection(self, listener: Callable[[Detection], None]) -> None:
        self._hub.detection_listeners.append(listener)

    def publish_detection_ack(self, ack: DetectionAck) -> None:
        """A ground station's: these detections of ``ack.node`` are stored (signed with
        its command key, which only ground stations hold)."""
        if self._hub.command_signer is None:
            raise GossipError("acknowledging detections needs the ground station's private key")
        sealed = self._hub.command_signer.seal(encode(ack))
        self._transport.put(self.keys.detect_ack(ack.node), sealed)

    def on_detection_ack(self, listener: Callable[[DetectionAck], None]) -> None:
        """A drone's: the ground station's acknowledgements of this node's detections;
        anything not signed by the ground station, or for another node, is refused."""
        assert self.node_id is not None, "a ground station has no detections to be acknowledged"
        me, hub = self.node_id, self._hub

        def heard(key: str, payload: bytes) -> None:
            if hub.command_verifier is None:
                hub.refuse("unverifiable (no ground-station key)", key)
                return
            try:
                body = hub.command_verifier.open(payload)
            except Rejected as r:
                hub.refuse(r.reason, key)
                return
            ack = decode(body)
            if not isinstance(ack, DetectionAck) or ack.node != me:
                hub.refuse("mismatched" if ack is not None else "malformed", key)
            elif not sane(ack):
                hub.refuse("hostile", key)
            else:
                listener(ack)

        self._subscriptions.append(self._transport.subscribe(self.keys.detect_ack(me), heard))

    def publish_log(self, msg: Command | Ack) -> None:
        """A copy of a command this ground station sent, or of the Ack it got, for recorders."""
        self._transport.put(self.keys.gcs_log, self._hub.seal(encode(msg)))

    def on_log(self, listener: Callable[[Command | Ack], None]) -> None:
        """Hear the ground stations' command logs (subscribed on first use)."""
        hub = self._hub
        hub.subscribe_once(self.keys.gcs_log, hub.log_listeners, hub.on_log)
        hub.log_listeners.append(listener)

    def on_state(self, listener: Callable[[NodeState], None]) -> None:
        """Every accepted state as it arrives (recorders; the table keeps only the newest)."""
        self._hub.state_listeners.append(listener)

    def on_beacon(self, listener: Callable[[RootBeacon], None]) -> None:
        self._hub.beacon_listeners.append(listener)

    def on_trace(self, listener: Callable[[ControlTrace], None]) -> None:
        """Hear the drones' control traces (subscribed on first use: drones do not need
        each other's, only ground stations and recorders do)."""
        hub = self._hub
        hub.subscribe_once(self.keys.all_traces, hub.trace_listeners, hub.on_trace)
        hub.trace_listeners.append(listener)

    # --- commands ----------------------------------------------------------------------
    def serve_commands(self, handler: CommandHandler) -> None:
        """Commands for this node go to ``handler``; repeats of a command id get the
        first answer again, so the GCS can retry without doing anything twice."""
        self._handler = handler

    def _on_query(self, key: str, payload: bytes, reply: Reply) -> None:
        me = self.node_id if self.node_id is not None else -1
        if self._hub.command_verifier is None:
            reply(self._hub.seal_ack(Ack("", me, False, "no ground-station key configured")))
            return
        try:
            body = self._hub.command_verifier.open(payload)
        except Rejected as r:
            self._hub.refuse(r.reason, key)
            reply(self._hub.seal_ack(Ack("", me, False, r.reason)))
            return
        cmd = decode(body)
        if not isinstance(cmd, Command):
            self._hub.refuse("malformed", key)
            reply(self._hub.seal_ack(Ack("", me, False, "malformed command")))
            return
        if not sane(cmd):  # e.g. a point at 1e308 m or a 1 MB id (kept in _answered)
            self._hub.refuse("hostile", key)
            reply(self._hub.seal_ack(Ack("", me, False, "hostile values in command")))
            return
        if cmd.id in self._answered:  # sealed afresh: a reused nonce would look replayed
            reply(self._hub.seal_ack(self._answered[cmd.id]))
            return
        if cmd.target != me:
            self._hub.refuse("mismatched", key)
            reply(self._hub.seal_ack(Ack(cmd.id, me, False, f"command is for node {cmd.target}")))
            return
        if cmd.action is Action.ROTATE_KEY:
            reply(self._hub.seal_ack(self._answer(cmd, self._rotate(cmd))))
            return
        if self._handler is None:
            reply(self._hub.seal_ack(Ack(cmd.id, me, False, "not accepting commands")))
            return
        task = asyncio.get_running_loop().create_task(self._handle(cmd, reply))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _rotate(self, cmd: Command) -> Ack:
        """The ground station's key replaced by the new one this command (signed by the
        current one) names."""
        me = self.node_id if self.node_id is not None else -1
        try:
            new = CommandKey.from_public_text(cmd.key or "")
            self._hub.rotate_command_key(new)
        except (ValueError, OSError, GossipError) as err:
            return Ack(cmd.id, me, False, f"key not rotated: {err}")
        _log.warning("node %s: ground-station key rotated to %s", me, new.key_id)
        return Ack(cmd.id, me, True, f"ground-station key now {new.key_id}")

    def _answer(self, cmd: Command, ack: Ack) -> Ack:
        """``ack`` remembered for ``cmd``'s id: a repeat gets it again, nothing is redone."""
        self._answered[cmd.id] = ack
        while len(self._answered) > 4096:
            self._answered.popitem(last=False)
        return ack

    async def _handle(self, cmd: Command, reply: Reply) -> None:
        me = self.node_id if self.node_id is not None else -1
        try:
            ack = await asyncio.wait_for(self._handler(cmd), self._settings.command_timeout_s)
        except Exception as err:  # a failing handler answers "no", it does not go silent
            _log.exception("command %s failed", cmd.id)
            ack = Ack(cmd.id, me, False, f"failed: {type(err).__name__}: {err}")
        if ack.command_id != cmd.id or ack.node != me:
            ack = Ack(cmd.id, me, ack.ok, ack.reason)
        reply(self._hub.seal_ack(self._answer(cmd, ack)))

    async def command(self, cmd: Command, timeout_s: float | None = None) -> Ack:
        """Send ``cmd`` to its target and return the verified Ack (NoAnswer on deadline)."""
        if self._hub.command_signer is None:
            raise GossipError("no ground-station private key: commands cannot be signed")
        if self._hub.verifier is None:
            raise GossipError("no fleet key configured: answers cannot be verified")
        timeout_s = timeout_s or self._settings.command_timeout_s
        payload = self._hub.command_signer.seal(encode(cmd))
        replies = await self._transport.query(self.keys.cmd(cmd.target), payload, timeout_s)
        for data in replies:
            try:
                ack = decode(self._hub.verifier.open(data))
            except Rejected as r:
                self._hub.refuse(r.reason, self.keys.cmd(cmd.target))
                continue
            if isinstance(ack, Ack) and ack.command_id in (cmd.id, "") and ack.node == cmd.target:
                return ack
        raise NoAnswer(f"node {cmd.target}: no valid answer to {cmd.action} in {timeout_s:g} s")
