"""Sockets and the event loop: one asyncio loop and one shared tick serve the whole fleet.

Vehicle ``i`` binds ``127.0.0.1:base_port + i`` (``base_port = 0``: an ephemeral port each)
and streams its telemetry to every client heard in the last PEER_TIMEOUT_S (an agent and,
say, a second ground station, as an autopilot serves each of its links), answering each
datagram to its sender. Until some client has spoken it stays quiet, unless
``remote_base_port`` names where to send first (vehicle ``i`` then sends to
``127.0.0.1:remote_base_port + i``, like PX4 SITL does).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from sitl_mock.faults import FaultInjector, LinkFault, Scenario
from sitl_mock.fleet import FleetConfig, FleetSim

_log = logging.getLogger(__name__)
HOST = "127.0.0.1"
PEER_TIMEOUT_S = 10.0  # a peer silent this long is no longer sent telemetry
Address = tuple[str, int]
T = TypeVar("T")


@dataclass(slots=True)
class TickStats:
    """How well the shared tick keeps real time (see docs/sitl_mock.md, "real time")."""

    ticks: int = 0
    late_ticks: int = 0  # woke more than one tick period after the scheduled time
    max_lag_s: float = 0.0
    busy_s: float = 0.0  # wall time spent inside tick work
    recent_lags: deque[float] = field(default_factory=lambda: deque(maxlen=4096))

    def lag_quantile(self, q: float) -> float:
        """Quantile of the recent tick lags (seconds late against the schedule)."""
        lags = sorted(self.recent_lags)
        return lags[min(len(lags) - 1, int(q * len(lags)))] if lags else 0.0


class _VehicleProtocol(asyncio.DatagramProtocol):
    def __init__(self, server: MockServer, index: int) -> None:
        self._server = server
        self._index = index

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self._server.on_datagram(self._index, data, addr)

    def error_received(self, exc: Exception) -> None:
        self._server.socket_errors += 1  # e.g. ICMP port unreachable from a gone client


class MockServer:
    """The fleet on UDP. Use ``async with MockServer(...)`` or ``start()``/``stop()``."""

    def __init__(self, config: FleetConfig, base_port: int = 14540,
                 remote_base_port: int | None = None, scenario: Scenario | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 rng: np.random.Generator | None = None) -> None:
        self.config = config
        self.clock = clock
        self.rng = rng if rng is not None else np.random.default_rng(config.seed)
        self.fleet = FleetSim(config, clock(), self.rng)
        self.links = [LinkFault() for _ in range(config.count)]
        self.faults = FaultInjector(self.fleet, self.links)
        self.base_port = base_port
        # who each vehicle talks to: its agent, and any other ground station or companion
        # heard within PEER_TIMEOUT_S (a fixed remote port never expires), as an autopilot
        # streams to each of its links
        self.peers: list[dict[Address, float]] = [
            {(HOST, remote_base_port + i): math.inf} if remote_base_port else {}
            for i in range(config.count)]
        self.scenario = scenario
        self.stats = TickStats()
        self.socket_errors = 0
        self.internal_errors = 0
        self.endpoints: list[Address] = []
        self._transports: list[asyncio.DatagramTransport] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tick_task: asyncio.Task[None] | None = None
        self._timers: list[asyncio.TimerHandle] = []

    async def __aenter__(self) -> MockServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Bind every vehicle's socket (all or none), start the tick and the scenario."""
        loop = self._loop = asyncio.get_running_loop()
        try:
            for i in range(self.config.count):
                port = self.base_port + i if self.base_port else 0
                transport, _ = await loop.create_datagram_endpoint(
                    lambda i=i: _VehicleProtocol(self, i), local_addr=(HOST, port))
                self._transports.append(transport)
                self.endpoints.append(transport.get_extra_info("sockname")[:2])
        except OSError:
            await self.stop()
            raise
        self._tick_task = loop.create_task(self._tick_loop())
        for event in self.scenario.events if self.scenario else []:
            self._timers.append(loop.call_later(event.at, self.faults.apply, event))

    async def stop(self) -> None:
        """Stop ticking and close every socket."""
        for handle in self._timers:
            handle.cancel()
        self._timers.clear()
        if self._tick_task is not None:
            self._tick_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._tick_task
            self._tick_task = None
        for transport in self._transports:
            transport.close()
        self._transports.clear()
        await asyncio.sleep(0)  # let the transports run connection_lost and release fds

    @property
    def closed(self) -> bool:
        return not self._transports

    async def _tick_loop(self) -> None:
        period = 1.0 / self.config.tick_hz
        stats = self.stats
        scheduled = self.clock()
        while True:
            scheduled += period
            delay = scheduled - self.clock()
            if delay > 0:
                await asyncio.sleep(delay)
            else:
                await asyncio.sleep(0)  # stay cooperative even when behind
            start = self.clock()
            lag = start - scheduled
            stats.ticks += 1
            stats.max_lag_s = max(stats.max_lag_s, lag)
            stats.recent_lags.append(lag)
            if lag > period:
                stats.late_ticks += 1
                scheduled = start  # skip missed ticks instead of bursting
            try:
                for index, frames in self.fleet.tick(start):
                    self._send(index, frames)
            except Exception:  # a bug must not stop the whole fleet
                self._internal_error("tick")
            stats.busy_s += self.clock() - start

    def _send(self, index: int, frames: list[bytes], to: Address | None = None) -> None:
        """``frames`` to every peer of the vehicle heard lately (``to``: that one only)."""
        link = self.links[index]
        if link.killed or not self._transports:
            return
        now = self.clock()
        heard = self.peers[index]
        for gone in [a for a, at in heard.items() if now - at > PEER_TIMEOUT_S]:
            del heard[gone]
        transport = self._transports[index]
        for peer in [to] if to is not None else list(heard):
            for frame in frames:
                if link.loss and self.rng.random() < link.loss:
                    continue
                if link.latency_s > 0 and self._loop is not None:
                    self._loop.call_later(link.latency_s, self._sendto, index, frame, peer)
                else:
                    transport.sendto(frame, peer)

    def _sendto(self, index: int, frame: bytes, peer: Address) -> None:
        if index < len(self._transports):
            self._transports[index].sendto(frame, peer)

    def on_datagram(self, index: int, data: bytes, addr: Address) -> None:
        """Socket callback: link faults, peer learning, then the protocol."""
        link = self.links[index]
        if link.killed or (link.loss and self.rng.random() < link.loss):
            return
        heard = self.peers[index]
        heard[addr] = max(heard.get(addr, -math.inf), self.clock())
        if link.latency_s > 0 and self._loop is not None:
            self._loop.call_later(link.latency_s, self._process, index, data, addr)
        else:
            self._process(index, data, addr)

    def _process(self, index: int, data: bytes, sender: Address) -> None:
        try:
            self._send(index, self.fleet.receive(index, data, self.clock()), to=sender)
        except Exception:  # input must never take a vehicle down; count and log
            self._internal_error(f"datagram for vehicle {index}")

    def _internal_error(self, where: str) -> None:
        self.internal_errors += 1
        if self.internal_errors <= 10:
            _log.exception("sitl-mock internal error in %s", where)

    def summary(self) -> dict[str, Any]:
        """Counters for logs and benchmarks."""
        totals: dict[str, int] = {}
        for v in self.fleet.vehicles:
            for name in v.ap.counters.__slots__:
                totals[name] = totals.get(name, 0) + getattr(v.ap.counters, name)
        s = self.stats
        return {"vehicles": len(self.fleet), "ticks": s.ticks, "late_ticks": s.late_ticks,
                "max_lag_s": round(s.max_lag_s, 4), "lag_p50_s": round(s.lag_quantile(0.5), 4),
                "lag_p99_s": round(s.lag_quantile(0.99), 4), "busy_s": round(s.busy_s, 3),
                "socket_errors": self.socket_errors, "internal_errors": self.internal_errors,
                **totals}


class FleetThread:
    """A :class:`MockServer` on its own thread and loop, for blocking clients (tests, demos)."""

    def __init__(self, server: MockServer, start_timeout_s: float = 10.0) -> None:
        self.server = server
        self._timeout = start_timeout_s
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="sitl-mock",
                                        daemon=True)

    def __enter__(self) -> FleetThread:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self.server.start(), self._loop).result(self._timeout)

    def call(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn(*args)`` on the server's loop thread and return its result."""
        async def run() -> T:
            return fn(*args)
        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(self._timeout)

    @property
    def ports(self) -> list[int]:
        return [port for _, port in self.server.endpoints]

    def stop(self) -> None:
        """Close the sockets and end the thread (idempotent, bounded by timeouts)."""
        if not self._thread.is_alive():
            return
        try:
            asyncio.run_coroutine_threadsafe(self.server.stop(), self._loop).result(self._timeout)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(self._timeout)
            if not self._thread.is_alive():
                self._loop.close()
