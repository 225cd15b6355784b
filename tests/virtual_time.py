"""asyncio on a virtual clock (looptime) for unit tests: the event loop's time jumps to
its next timer whenever nothing else can run, so sleeps and timeouts cost no real time
and every wait ends at exactly the loop time it asks for. Code under test must take its
durations from ``asyncio.get_running_loop().time`` (``loop_clock``) for that to hold."""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any, TypeVar

import looptime

T = TypeVar("T")
START = 1000.0  # loop time at the start of every run


def run(main: Coroutine[Any, Any, T], start: float = START) -> T:
    """``asyncio.run(main)`` on a fresh virtual-clock loop."""
    with asyncio.Runner(loop_factory=lambda: looptime.new_event_loop(start=start)) as runner:
        return runner.run(main)


def loop_clock() -> float:
    """The running loop's (virtual) time: a clock for the code under test."""
    return asyncio.get_running_loop().time()
