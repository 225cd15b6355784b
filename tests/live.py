"""A fleet that outlives single tests: an event loop in its own thread, and a handle to
wait on and command a LocalFleet from synchronous tests."""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from collections.abc import Awaitable, Callable, Iterator
from typing import TypeVar

import numpy as np

from swarmctl.agent.phases import Phase
from swarmctl.config import Config
from swarmctl.demo.local_fleet import LocalFleet
from swarmctl.gossip.faulty import GossipFaults
from swarmctl.gossip.messages import Action, Command

T = TypeVar("T")


class LoopThread:
    """An event loop in its own thread, so that one fleet outlives single tests."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self._thread.start()

    def run(self, coro: Awaitable[T], timeout: float = 180.0) -> T:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10)


@contextlib.contextmanager
def flying(
    config: Config,
    count: int,
    monitoring_within_s: float | None = None,
    faults: GossipFaults | None = None,
) -> Iterator[Flight]:
    """A LocalFleet of ``count`` drones on its own loop thread, closed on the way out (also
    after a failure); ``monitoring_within_s``: first wait until every agent monitors;
    ``faults``: each agent on a session of its own through them (LocalFleet)."""
    loop = LoopThread()
    fleet = LocalFleet(config, count, faults=faults)
    try:
        loop.run(fleet.__aenter__(), 60)
        flight = Flight(loop, fleet)
        if monitoring_within_s is not None:
            flight.wait(
                lambda: all(a.phase is Phase.MONITORING for a in fleet.agents),
                monitoring_within_s,
            )
        yield flight
    finally:
        loop.run(fleet.close(), 60)
        loop.stop()


class Flight:
    def __init__(self, loop: LoopThread, fleet: LocalFleet) -> None:
        self.loop, self.fleet = loop, fleet
        self.formed_at = math.nan
        self.snapshots: dict[str, np.ndarray] = {}

    def live(self) -> list:
        """Agents whose task still runs."""
        return [a for a, t in zip(self.fleet.agents, self.fleet.tasks, strict=True) if not t.done()]

    def wait(self, what: Callable[[], bool], timeout_s: float, step_s: float = 0.25) -> float:
        """Seconds until ``what()`` held (AssertionError on the deadline)."""
        start = time.monotonic()

        async def poll() -> float:
            while not what():
                if time.monotonic() - start > timeout_s:
                    raise AssertionError(f"not within {timeout_s:g} s")
                await asyncio.sleep(step_s)
            return time.monotonic() - start

        return self.loop.run(poll(), timeout_s + 10)

    def sleep(self, seconds: float) -> None:
        self.loop.run(asyncio.sleep(seconds), seconds + 10)

    def command(self, target: int, action: Action, **kw) -> object:
        cmd = Command(f"t-{target}-{action}-{time.time_ns()}", target, action, time.time(), **kw)
        return self.loop.run(self.fleet.observer.command(cmd, 3.0))
