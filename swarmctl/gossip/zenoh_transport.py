"""The Zenoh transport: a zenoh session, with everything it delivers handled on the loop.

Zenoh delivers on its own threads; a callback there only schedules the real work on the
loop with ``call_soon_threadsafe``, so gossip state is touched by one thread only. That
costs a GIL hand-over per sample, nothing for one drone hearing its neighbours, but a
process that hears thousands of samples a second (many agents of one ``launch``, a ground
station of a large fleet) is ``batched``: samples wait in a zenoh ring channel per
subscriber and the loop takes them every ``POLL_S`` (a callback subscriber made each put
three times dearer and starved a 100-agent process's loop; polling costs one drone ~1.5%
of a core, which is why it is not the default). Queries and liveliness changes (rare)
always come as callbacks.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections import OrderedDict, deque
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

from swarmctl.gossip.transport import Deliver, Handle, Serve, TokenChange

_log = logging.getLogger(__name__)
PUBLISHERS = 4096  # declared publishers kept per session (a 1000-agent process: ~4 keys each)
POLL_S = 0.01  # how often the loop takes the samples waiting in the ring channels
RING = 8192  # samples a subscriber's ring holds (then the oldest go): 8 s of a 200-drone fleet


def zenoh_config(
    file: str | Path | None = None,
    *,
    mode: str | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool | None = None,
) -> zenoh.Config:
    """A zenoh configuration: a JSON5 file (configs/zenoh/), then explicit overrides."""
    config = zenoh.Config.from_file(str(file)) if file else zenoh.Config()
    if mode:
        config.insert_json5("mode", json.dumps(mode))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if multicast_scouting is not None:
        config.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    return config


class ZenohTransport:
    def __init__(
        self, session: zenoh.Session, loop: asyncio.AbstractEventLoop, batched: bool = False
    ) -> None:
        self._session, self._loop, self._batched = session, loop, batched
        self._declared: list[_Declared] = []
        self._closed = False
        self._pending: deque[tuple[Callable[..., None], tuple[object, ...]]] = deque()
        self._drain_scheduled = False
        self._publishers: OrderedDict[str, zenoh.Publisher] = OrderedDict()
        self._rings: list[_Ring] = []
        self._poller: asyncio.Task[None] | None = None

    @classmethod
    async def open(
        cls, config: zenoh.Config, timeout_s: float = 10.0, batched: bool = False
    ) -> ZenohTransport:
        loop = asyncio.get_running_loop()
        session = await asyncio.wait_for(asyncio.to_thread(zenoh.open, config), timeout_s)
        return cls(session, loop, batched)

    def _later(self, fn: Callable[..., None], *args: object) -> None:
        """Hand a zenoh-thread callback to the loop. Calls queue up and one wake-up runs
        them all: at fleet rates (thousands of samples a second) a wake-up per sample
        would cost more than the samples."""
        if self._closed:
            return
        self._pending.append((fn, args))
        if not self._drain_scheduled:
            self._drain_scheduled = True
            with contextlib.suppress(RuntimeError):  # the loop is gone: we are shutting down
                self._loop.call_soon_threadsafe(self._drain)

    def _drain(self) -> None:
        self._drain_scheduled = False  # before popping: a call queued from now on re-arms it
        self._take_samples()  # what arrived before a token change is handled before it
        pending = self._pending
        while pending and not self._closed:
            fn, args = pending.popleft()
            try:
                fn(*args)
            except Exception:  # one bad callback must not strand the ones queued behind it
                _log.exception("zenoh callback %s failed", getattr(fn, "__name__", fn))

    def _keep(self, entity: object) -> Handle:
        return _Declared(entity, self._declared)

    def put(self, key: str, payload: bytes) -> None:
        """Through a publisher declared once per key (a third cheaper than ``Session.put``,
        which resolves the key each time); the least recently used go beyond
        ``PUBLISHERS`` keys (a drone's state key changes with its cell)."""
        if self._closed:
            return
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._publishers[key] = self._session.declare_publisher(key)
            if len(self._publishers) > PUBLISHERS:
                with contextlib.suppress(zenoh.ZError):
                    self._publishers.popitem(last=False)[1].undeclare()
        else:
            self._publishers.move_to_end(key)
        publisher.put(payload)

    def subscribe(self, keyexpr: str, deliver: Deliver) -> Handle:
        if not self._batched:

            def on_sample(sample: zenoh.Sample) -> None:
                self._later(deliver, str(sample.key_expr), sample.payload.to_bytes())

            return self._keep(self._session.declare_subscriber(keyexpr, on_sample))
        subscriber = self._session.declare_subscriber(keyexpr, zenoh.handlers.RingChannel(RING))
        ring = _Ring(subscriber, deliver, self._rings)
        if self._poller is None:
            self._poller = self._loop.create_task(self._poll(), name="zenoh samples")
        return ring

    async def _poll(self) -> None:
        while not self._closed:
            await asyncio.sleep(POLL_S)
            try:
                self._take_samples()
            except Exception:  # never the end of hearing the fleet
                _log.exception("taking zenoh samples failed")

    def _take_samples(self) -> None:
        for ring in list(self._rings):
            for _ in range(RING):  # at most a ring's worth each: a flood cannot hold the loop
                if not ring.active:
                    break
                try:
                    sample = ring.subscriber.try_recv()
                except zenoh.ZError:  # undeclared with its session
                    break
                if sample is None:
                    break
                try:
                    ring.deliver(str(sample.key_expr), sample.payload.to_bytes())
                except Exception:  # one bad delivery must not strand the samples behind it
                    _log.exception("zenoh sample on %s failed", sample.key_expr)

    def serve(self, key: str, serve: Serve) -> Handle:
        def on_query(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self._later(self._answer, query, payload, serve)

        return self._keep(self._session.declare_queryable(key, on_query))

    def _answer(self, query: zenoh.Query, payload: bytes, serve: Serve) -> None:
        def reply(data: bytes) -> None:
            try:
                query.reply(query.key_expr, data)
            except zenoh.ZError:  # the querier gave up (deadline passed)
                _log.debug("late reply to %s dropped", query.key_expr)
            finally:
                query.drop()  # the final reply: the querier stops waiting for us

        serve(str(query.key_expr), payload, reply)

    async def query(self, key: str, payload: bytes, timeout_s: float) -> list[bytes]:
        """The replies that came before ``timeout_s``. Non-blocking (replies arrive on a
        callback), so a ground station can have many queries in flight at once."""
        loop = asyncio.get_running_loop()
        done: asyncio.Future[None] = loop.create_future()
        replies: list[bytes] = []

        def later(fn: Callable[..., None], *args: object) -> None:
            with contextlib.suppress(RuntimeError):  # the loop is gone: nobody waits
                loop.call_soon_threadsafe(fn, *args)

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                later(replies.append, reply.ok.payload.to_bytes())

        def finished() -> None:  # after every reply, on the loop: mark the query done
            if not done.done():
                done.set_result(None)

        handler = zenoh.handlers.Callback(on_reply, lambda: later(finished))
        self._session.get(key, handler, payload=payload, timeout=timeout_s)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(asyncio.shield(done), timeout_s + 2.0)
        return replies

    def declare_token(self, key: str) -> Handle:
        return self._keep(self._session.liveliness().declare_token(key))

    def watch_tokens(self, keyexpr: str, changed: TokenChange) -> Handle:
        def on_change(sample: zenoh.Sample) -> None:
            self._later(changed, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self._keep(
            self._session.liveliness().declare_subscriber(keyexpr, on_change, history=True)
        )

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._poller is not None:
            self._poller.cancel()
            await asyncio.gather(self._poller, return_exceptions=True)
        for ring in list(self._rings):
            ring.undeclare()
        for publisher in self._publishers.values():
            with contextlib.suppress(zenoh.ZError):
                publisher.undeclare()
        self._publishers.clear()
        for handle in reversed(list(self._declared)):
            handle.undeclare()
        await asyncio.to_thread(self._session.close)


class _Declared:
    """A zenoh entity that forgets itself from its session's list when undeclared."""

    def __init__(self, entity: object, registry: list[_Declared]) -> None:
        self._entity, self._registry = entity, registry
        registry.append(self)

    def undeclare(self) -> None:
        if self._entity is None:
            return
        entity, self._entity = self._entity, None
        self._registry.remove(self)
        with contextlib.suppress(zenoh.ZError):  # already gone with its session
            entity.undeclare()  # type: ignore[attr-defined]


class _Ring:
    """A subscriber whose samples wait in a ring channel for the loop's next poll."""

    def __init__(self, subscriber: zenoh.Subscriber, deliver: Deliver, rings: list[_Ring]) -> None:
        self.subscriber, self.deliver, self._rings = subscriber, deliver, rings
        self.active = True
        rings.append(self)

    def undeclare(self) -> None:
        if not self.active:
            return
        self.active = False
        self._rings.remove(self)
        with contextlib.suppress(zenoh.ZError):  # already gone with its session
            self.subscriber.undeclare()
