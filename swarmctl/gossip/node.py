"""The Gossip port: what one drone (or the ground station) knows of the others.

``GossipNode`` is the same logic over any ``Transport`` (Zenoh or in-memory): it publishes
its own state and beacons, keeps a neighbour table that forgets stale or departed nodes,
verifies everything it is configured to verify, and serves and sends signed commands.
Nothing that arrives from the network can raise out of it: bad input is dropped, counted
and logged at most once per ``LOG_EVERY_S`` per reason.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Awaitable, Callable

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
)
from swarmctl.gossip.security import FleetKey, Rejected, Signer, Verifier
from swarmctl.gossip.settings import GossipSettings
from swarmctl.gossip.transport import Handle, Reply, Transport

_log = logging.getLogger(__name__)
LOG_EVERY_S = 10.0
CommandHandler = Callable[[Command], Awaitable[Ack]]


class GossipError(Exception):
    """A gossip operation that could not be done."""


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
    ) -> None:
        """``node_id`` None: a ground station (hears everything, serves no commands)."""
        self._transport, self._settings, self._clock = transport, settings, clock
        self.node_id = node_id
        self.keys = Keys(settings.fleet, settings.cell_m)
        self._signer = Signer(key, clock) if key else None
        self._verifier = Verifier(key, clock, settings.timestamp_window_s) if key else None
        self._sharded = node_id is not None and settings.sharded(fleet_size)
        self._states: dict[int, tuple[float, NodeState]] = {}  # id -> (heard at, state)
        self._beacons: dict[int, tuple[float, RootBeacon]] = {}  # channel -> ...
        self._alive: set[int] = set()
        self._handles: list[Handle] = []
        self._token: Handle | None = None
        self._cells: dict[Cell, Handle] = {}
        self._handler: CommandHandler | None = None
        self._answered: OrderedDict[str, Ack] = OrderedDict()  # command id -> its answer
        self._tasks: set[asyncio.Task[None]] = set()
        self._detection_listeners: list[Callable[[Detection], None]] = []
        self._trace_listeners: list[Callable[[ControlTrace], None]] = []
        self._log_listeners: list[Callable[[Command | Ack], None]] = []
        self._state_listeners: list[Callable[[NodeState], None]] = []
        self._beacon_listeners: list[Callable[[RootBeacon], None]] = []
        self._seq = 0
        self._sent: deque[int] = deque(maxlen=256)  # own recent state seqs (duplicate ids)
        self.duplicate_id = False  # someone else announces this node's id
        self._last_log: dict[str, float] = {}
        self.counters: Counter[str] = Counter()

    # --- lifecycle ---------------------------------------------------------------------
    async def start(self, position: tuple[float, float] | None = None) -> None:
        t, k = self._transport, self.keys
        if not self._sharded:
            self._handles.append(t.subscribe(k.all_states, self._on_state))
        elif position is not None:
            self.set_position(*position)
        self._handles.append(t.subscribe(k.all_roots, self._on_beacon))
        self._handles.append(t.subscribe(k.all_detections, self._on_detection))
        self._handles.append(t.watch_tokens(k.all_alive, self._on_token))
        if self.node_id is not None:
            self._handles.append(t.serve(k.cmd(self.node_id), self._on_query))
            self.set_present(True)

    async def close(self) -> None:
        self.set_present(False)
        for handle in [*self._cells.values(), *reversed(self._handles)]:
            handle.undeclare()
        self._cells.clear()
        self._handles.clear()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        await self._transport.close()

    @property
    def sharded(self) -> bool:
        return self._sharded

    def set_position(self, x: float, y: float) -> None:
        """Follow the drone: when it changes cell, subscribe to its new 3 x 3 block (the
        new cells first, then drop the old ones, so no state is missed in between)."""
        if not self._sharded:
            return
        wanted = self.keys.block(self.keys.cell_of(x, y))
        for cell in wanted - self._cells.keys():
            self._cells[cell] = self._transport.subscribe(self.keys.states_in(cell), self._on_state)
        for cell in set(self._cells) - wanted:
            self._cells.pop(cell).undeclare()

    # --- publishing --------------------------------------------------------------------
    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def publish_state(self, state: NodeState) -> None:
        self._sent.append(state.seq)
        self.set_position(*state.pos)
        key = self.keys.state(self.keys.cell_of(*state.pos), state.id)
        self._transport.put(key, self._maybe_seal(encode(state)))

    def publish_beacon(self, beacon: RootBeacon) -> None:
        self._transport.put(self.keys.root(beacon.channel), self._maybe_seal(encode(beacon)))

    def publish_detection(self, detection: Detection) -> None:
        self._transport.put(self.keys.detect(detection.node), self._maybe_seal(encode(detection)))

    def publish_trace(self, trace: ControlTrace) -> None:
        self._transport.put(self.keys.trace(trace.node), self._maybe_seal(encode(trace)))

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

    def _maybe_seal(self, body: bytes) -> bytes:
        if self._settings.sign_states:
            if self._signer is None:
                raise GossipError("sign_states is on but no fleet key is configured")
            return self._signer.seal(body)
        return body

    # --- what we know ------------------------------------------------------------------
    def neighbours(self) -> list[NodeState]:
        """Fresh states of the other nodes (heard within neighbour_timeout_s, not gone)."""
        horizon = self._clock() - self._settings.neighbour_timeout_s
        for node in [n for n, (heard, _) in self._states.items() if heard < horizon]:
            del self._states[node]
        return [s for n, (_, s) in self._states.items() if n != self.node_id]

    def beacon(self, channel: int) -> RootBeacon | None:
        """The fresh root beacon of ``channel``, if any."""
        entry = self.beacon_entry(channel)
        return entry[1] if entry else None

    def beacon_entry(self, channel: int) -> tuple[float, RootBeacon] | None:
        """(when it was heard, on this node's clock; the beacon), if fresh."""
        entry = self._beacons.get(channel)
        if entry is None or entry[0] < self._clock() - self._settings.neighbour_timeout_s:
            return None
        return entry

    @property
    def signs(self) -> bool:
        """It holds the fleet key (it can sign commands)."""
        return self._signer is not None

    @property
    def alive(self) -> frozenset[int]:
        """Nodes whose liveliness token is present (their session is up)."""
        return frozenset(self._alive)

    def on_detection(self, listener: Callable[[Detection], None]) -> None:
        self._detection_listeners.append(listener)

    def publish_log(self, msg: Command | Ack) -> None:
        """A copy of a command this ground station sent, or of the Ack it got, for recorders."""
        self._transport.put(self.keys.gcs_log, self._maybe_seal(encode(msg)))

    def on_log(self, listener: Callable[[Command | Ack], None]) -> None:
        """Hear the ground stations' command logs (subscribed on first use)."""
        if not self._log_listeners:
            self._handles.append(self._transport.subscribe(self.keys.gcs_log, self._on_log))
        self._log_listeners.append(listener)

    def on_state(self, listener: Callable[[NodeState], None]) -> None:
        """Every accepted state as it arrives (recorders; the table keeps only the newest)."""
        self._state_listeners.append(listener)

    def on_beacon(self, listener: Callable[[RootBeacon], None]) -> None:
        self._beacon_listeners.append(listener)

    def on_trace(self, listener: Callable[[ControlTrace], None]) -> None:
        """Hear the drones' control traces (subscribed on first use: drones do not need
        each other's, only ground stations and recorders do)."""
        if not self._trace_listeners:
            self._handles.append(self._transport.subscribe(self.keys.all_traces, self._on_trace))
        self._trace_listeners.append(listener)

    # --- receiving ---------------------------------------------------------------------
    def _refuse(self, reason: str, where: str) -> None:
        self.counters[f"refused {reason}"] += 1
        now = self._clock()
        if now - self._last_log.get(reason, -LOG_EVERY_S) >= LOG_EVERY_S:
            self._last_log[reason] = now
            total = self.counters[f"refused {reason}"]
            _log.warning("refused %s message on %s (%d so far)", reason, where, total)

    def _receive(self, key: str, payload: bytes, signed: bool) -> Message | None:
        if signed:
            if self._verifier is None:
                self._refuse("unverifiable (no fleet key)", key)
                return None
            try:
                payload = self._verifier.open(payload)
            except Rejected as r:
                self._refuse(r.reason, key)
                return None
        msg = decode(payload)
        if msg is None:
            self._refuse("malformed", key)
        return msg

    def _on_state(self, key: str, payload: bytes) -> None:
        msg = self._receive(key, payload, self._settings.sign_states)
        if msg is None:
            return
        if not isinstance(msg, NodeState) or Keys.last_int(key) != msg.id:
            self._refuse("mismatched", key)
            return
        if msg.id == self.node_id:
            if msg.seq not in self._sent:  # not an echo of mine: a second node with my id
                self.duplicate_id = True
                self._refuse("duplicate id", key)
            return
        old = self._states.get(msg.id)
        if old is not None and (msg.t, msg.seq) <= (old[1].t, old[1].seq):
            self.counters["old state"] += 1
            return
        self._states[msg.id] = (self._clock(), msg)
        self.counters["states"] += 1
        for listener in self._state_listeners:
            listener(msg)

    def _on_beacon(self, key: str, payload: bytes) -> None:
        msg = self._receive(key, payload, self._settings.sign_states)
        if msg is None:
            return
        if not isinstance(msg, RootBeacon) or Keys.last_int(key) != msg.channel:
            self._refuse("mismatched", key)
            return
        for listener in self._beacon_listeners:  # every verified beacon, also losing ones
            listener(msg)
        # per channel the best claim wins: higher epoch, then the lower root id (two nodes
        # that both elected themselves), then the newer beacon; a stale entry always yields
        now, old = self._clock(), self._beacons.get(msg.channel)
        fresh = old is not None and old[0] >= now - self._settings.neighbour_timeout_s
        if fresh and (msg.epoch, -msg.root, msg.t) <= (old[1].epoch, -old[1].root, old[1].t):
            self.counters["old beacon"] += 1
            return
        self._beacons[msg.channel] = (now, msg)

    def _on_detection(self, key: str, payload: bytes) -> None:
        self._dispatch(key, payload, Detection, self._detection_listeners)

    def _on_trace(self, key: str, payload: bytes) -> None:
        self._dispatch(key, payload, ControlTrace, self._trace_listeners)

    def _on_log(self, key: str, payload: bytes) -> None:
        self._dispatch(key, payload, (Command, Ack), self._log_listeners)

    def _dispatch(self, key: str, payload: bytes, kind: type | tuple, listeners: list) -> None:
        msg = self._receive(key, payload, self._settings.sign_states)
        if isinstance(msg, kind):
            for listener in listeners:
                listener(msg)
        elif msg is not None:
            self._refuse("mismatched", key)

    def _on_token(self, key: str, alive: bool) -> None:
        node = Keys.last_int(key)
        if node is None:
            return
        if alive:
            self._alive.add(node)
        else:  # its session ended: gone now, not after neighbour_timeout_s
            self._alive.discard(node)
            self._states.pop(node, None)

    # --- commands ----------------------------------------------------------------------
    def serve_commands(self, handler: CommandHandler) -> None:
        """Commands for this node go to ``handler``; repeats of a command id get the
        first answer again, so the GCS can retry without doing anything twice."""
        self._handler = handler

    def _seal_ack(self, ack: Ack) -> bytes:
        body = encode(ack)
        return self._signer.seal(body) if self._signer else body

    def _on_query(self, key: str, payload: bytes, reply: Reply) -> None:
        me = self.node_id if self.node_id is not None else -1
        if self._verifier is None:
            reply(self._seal_ack(Ack("", me, False, "no fleet key configured")))
            return
        try:
            body = self._verifier.open(payload)
        except Rejected as r:
            self._refuse(r.reason, key)
            reply(self._seal_ack(Ack("", me, False, r.reason)))
            return
        cmd = decode(body)
        if not isinstance(cmd, Command):
            self._refuse("malformed", key)
            reply(self._seal_ack(Ack("", me, False, "malformed command")))
            return
        if cmd.id in self._answered:  # sealed afresh: a reused nonce would look replayed
            reply(self._seal_ack(self._answered[cmd.id]))
            return
        if cmd.target != me:
            reply(self._seal_ack(Ack(cmd.id, me, False, f"command is for node {cmd.target}")))
            return
        if self._handler is None:
            reply(self._seal_ack(Ack(cmd.id, me, False, "not accepting commands")))
            return
        task = asyncio.get_running_loop().create_task(self._handle(cmd, reply))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _handle(self, cmd: Command, reply: Reply) -> None:
        me = self.node_id if self.node_id is not None else -1
        try:
            ack = await asyncio.wait_for(self._handler(cmd), self._settings.command_timeout_s)
        except Exception as err:  # a failing handler answers "no", it does not go silent
            _log.exception("command %s failed", cmd.id)
            ack = Ack(cmd.id, me, False, f"failed: {type(err).__name__}: {err}")
        if ack.command_id != cmd.id or ack.node != me:
            ack = Ack(cmd.id, me, ack.ok, ack.reason)
        self._answered[cmd.id] = ack
        while len(self._answered) > 4096:
            self._answered.popitem(last=False)
        reply(self._seal_ack(ack))

    async def command(self, cmd: Command, timeout_s: float | None = None) -> Ack:
        """Send ``cmd`` to its target and return the verified Ack (NoAnswer on deadline)."""
        if self._signer is None or self._verifier is None:
            raise GossipError("no fleet key configured: commands cannot be signed")
        timeout_s = timeout_s or self._settings.command_timeout_s
        payload = self._signer.seal(encode(cmd))
        replies = await self._transport.query(self.keys.cmd(cmd.target), payload, timeout_s)
        for data in replies:
            try:
                ack = decode(self._verifier.open(data))
            except Rejected as r:
                self._refuse(r.reason, self.keys.cmd(cmd.target))
                continue
            if isinstance(ack, Ack) and ack.command_id in (cmd.id, "") and ack.node == cmd.target:
                return ack
        raise NoAnswer(f"node {cmd.target}: no valid answer to {cmd.action} in {timeout_s:g} s")
