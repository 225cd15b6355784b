"""The transport under the gossip: publish/subscribe, queries, liveliness tokens.

Two implementations behave alike: ``ZenohTransport`` (swarmctl.gossip.zenoh_transport)
and ``MemoryTransport`` (one shared ``MemoryBus`` per test). Callbacks always run on the
event loop that opened the transport, whatever thread the network delivers on.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import zenoh

Deliver = Callable[[str, bytes], None]  # (key, payload)
Reply = Callable[[bytes], None]
Serve = Callable[[str, bytes, Reply], None]  # (key, payload, reply once)
TokenChange = Callable[[str, bool], None]  # (key, alive)


class Handle(Protocol):
    def undeclare(self) -> None: ...


class Transport(Protocol):
    def put(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, keyexpr: str, deliver: Deliver) -> Handle: ...

    def serve(self, key: str, serve: Serve) -> Handle: ...

    async def query(self, key: str, payload: bytes, timeout_s: float) -> list[bytes]:
        """Replies to a query, as many as arrived before the deadline."""
        ...

    def declare_token(self, key: str) -> Handle: ...

    def watch_tokens(self, keyexpr: str, changed: TokenChange) -> Handle:
        """Token appearances and disappearances; present tokens are reported at once."""
        ...

    async def close(self) -> None: ...


class Wrapper:
    """A transport that passes everything to ``inner``: a wrapper (a drill's losses, a
    benchmark's counting) overrides only what it changes."""

    def __init__(self, inner: Transport) -> None:
        self.inner = inner

    def put(self, key: str, payload: bytes) -> None:
        self.inner.put(key, payload)

    def subscribe(self, keyexpr: str, deliver: Deliver) -> Handle:
        return self.inner.subscribe(keyexpr, deliver)

    def serve(self, key: str, serve: Serve) -> Handle:
        return self.inner.serve(key, serve)

    async def query(self, key: str, payload: bytes, timeout_s: float) -> list[bytes]:
        return await self.inner.query(key, payload, timeout_s)

    def declare_token(self, key: str) -> Handle:
        return self.inner.declare_token(key)

    def watch_tokens(self, keyexpr: str, changed: TokenChange) -> Handle:
        return self.inner.watch_tokens(keyexpr, changed)

    async def close(self) -> None:
        await self.inner.close()


def intersects(a: str, b: str) -> bool:
    """Zenoh's own key-expression matching, so both transports route identically."""
    return zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))


@dataclass
class _Entry:
    owner: MemoryTransport
    keyexpr: str
    callback: Callable[..., None]
    active: bool = True

    def undeclare(self) -> None:
        if self.active:
            self.active = False
            self.owner.bus.remove(self)


@dataclass
class MemoryBus:
    """Everything several in-process ``MemoryTransport`` sessions share."""

    subscribers: list[_Entry] = field(default_factory=list)
    queryables: list[_Entry] = field(default_factory=list)
    tokens: list[_Entry] = field(default_factory=list)
    watchers: list[_Entry] = field(default_factory=list)

    def remove(self, entry: _Entry) -> None:
        for group in (self.subscribers, self.queryables, self.watchers):
            if entry in group:
                group.remove(entry)
        if entry in self.tokens:
            self.tokens.remove(entry)
            self._tell_watchers(entry.keyexpr, False)

    def _tell_watchers(self, key: str, alive: bool) -> None:
        for w in list(self.watchers):
            if intersects(w.keyexpr, key):
                w.owner.later(w.callback, key, alive)


class MemoryTransport:
    """One in-process session on a MemoryBus; delivery hops through the loop like Zenoh's."""

    def __init__(self, bus: MemoryBus) -> None:
        self.bus = bus
        self._loop = asyncio.get_running_loop()
        self._mine: list[_Entry] = []
        self._closed = False

    def later(self, fn: Callable[..., None], *args: object) -> None:
        if not self._closed:
            with contextlib.suppress(RuntimeError):  # the receiving loop already closed
                self._loop.call_soon_threadsafe(self._run, fn, args)

    def _run(self, fn: Callable[..., None], args: tuple[object, ...]) -> None:
        if not self._closed:
            fn(*args)

    def _declare(self, group: list[_Entry], keyexpr: str, callback: Callable[..., None]) -> _Entry:
        if self._closed:
            raise RuntimeError("transport closed")
        entry = _Entry(self, keyexpr, callback)
        group.append(entry)
        self._mine.append(entry)
        return entry

    def put(self, key: str, payload: bytes) -> None:
        if self._closed:
            return
        for s in list(self.bus.subscribers):
            if intersects(s.keyexpr, key):
                s.owner.later(s.callback, key, payload)

    def subscribe(self, keyexpr: str, deliver: Deliver) -> Handle:
        return self._declare(self.bus.subscribers, keyexpr, deliver)

    def serve(self, key: str, serve: Serve) -> Handle:
        return self._declare(self.bus.queryables, key, serve)

    async def query(self, key: str, payload: bytes, timeout_s: float) -> list[bytes]:
        replies: list[bytes] = []
        pending = [q for q in self.bus.queryables if intersects(q.keyexpr, key)]
        done = asyncio.Event()
        remaining = [len(pending)]

        def reply_for() -> Reply:
            answered = [False]

            def reply(data: bytes) -> None:  # runs on the server's loop
                if answered[0]:
                    return
                answered[0] = True
                self.later(collect, data)

            return reply

        def collect(data: bytes) -> None:
            replies.append(data)
            remaining[0] -= 1
            if remaining[0] <= 0:
                done.set()

        for q in pending:
            q.owner.later(q.callback, key, payload, reply_for())
        if pending:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(done.wait(), timeout_s)
        return replies

    def declare_token(self, key: str) -> Handle:
        entry = self._declare(self.bus.tokens, key, lambda: None)
        self.bus._tell_watchers(key, True)
        return entry

    def watch_tokens(self, keyexpr: str, changed: TokenChange) -> Handle:
        entry = self._declare(self.bus.watchers, keyexpr, changed)
        for token in list(self.bus.tokens):
            if intersects(keyexpr, token.keyexpr):
                self.later(changed, token.keyexpr, True)
        return entry

    async def close(self) -> None:
        for entry in list(self._mine):
            entry.undeclare()
        self._mine.clear()
        self._closed = True
