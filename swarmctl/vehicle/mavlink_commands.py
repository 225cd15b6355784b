"""MAVLink command protocol and condition waits for the pymavlink adapter, socket-free.

``CommandSender`` sends COMMAND_LONG until a final COMMAND_ACK (retried with an increasing
confirmation number), one command id at a time since an ACK names only the command, and
accepts only ACKs addressed to us. ``Waiters`` lets an operation wait until a condition on
received state holds. Both fail everything pending with LinkLost when the link closes.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as M

from swarmctl.vehicle.types import CommandDenied, CommandTimeout, LinkLost

RETRY_S = 0.5  # COMMAND_LONG resend period while no ACK came back
Clock = Callable[[], float]


def command_name(command: int) -> str:
    entry = M.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry else str(command)


def result_name(result: int) -> str:
    entry = M.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry else str(result)


class CommandSender:
    def __init__(self, send: Callable[[int, int, tuple[float, ...]], None], clock: Clock) -> None:
        """``send(command, confirmation, params)`` puts one COMMAND_LONG on the wire."""
        self._send, self._clock = send, clock
        self._pending: dict[int, asyncio.Future[int]] = {}
        self._in_progress: set[int] = set()
        self._locks: dict[int, asyncio.Lock] = {}
        self._closed = False

    async def run(self, command: int, params: tuple[float, ...], timeout_s: float) -> None:
        """Until ACCEPTED (returns), another final result (CommandDenied) or the deadline
        (CommandTimeout); LinkLost if the link closes meanwhile."""
        async with self._locks.setdefault(command, asyncio.Lock()):
            await self._run_once(command, (*params, *([0.0] * (7 - len(params)))), timeout_s)

    async def _run_once(self, command: int, params: tuple[float, ...], timeout_s: float) -> None:
        name = command_name(command)
        fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        self._pending[command] = fut
        deadline = self._clock() + timeout_s
        try:
            confirmation = 0
            while not fut.done() and self._clock() < deadline:
                if self._closed:
                    raise LinkLost(f"{name}: link closed")
                if command not in self._in_progress:  # working on it: do not start it again
                    self._send(command, min(confirmation, 255), params)
                    confirmation += 1
                with contextlib.suppress(TimeoutError):
                    wait = max(0.0, min(RETRY_S, deadline - self._clock()))
                    await asyncio.wait_for(asyncio.shield(fut), wait)
        finally:
            self._pending.pop(command, None)
            self._in_progress.discard(command)
        if not fut.done():
            fut.cancel()
            raise CommandTimeout(f"{name}: no answer within {timeout_s:g} s")
        result = fut.result()  # raises LinkLost if close() failed it
        if result != M.MAV_RESULT_ACCEPTED:
            raise CommandDenied(name, result_name(result))

    def on_ack(self, msg: M.MAVLink_command_ack_message, own_sysid: int, own_compid: int) -> None:
        """Take a COMMAND_ACK if it is for us (target 0 means anyone on old firmware)."""
        if msg.target_system not in (0, own_sysid) or msg.target_component not in (0, own_compid):
            return
        fut = self._pending.get(msg.command)
        if fut is None or fut.done():
            return
        if msg.result == M.MAV_RESULT_IN_PROGRESS:
            self._in_progress.add(msg.command)
        else:
            fut.set_result(msg.result)

    def close(self) -> None:
        self._closed = True
        for fut in self._pending.values():
            if not fut.done():
                fut.set_exception(LinkLost("link closed"))


class Waiters:
    """Operations waiting for a condition on received state, re-checked on every message."""

    def __init__(self) -> None:
        self._waiting: list[tuple[Callable[[], bool], asyncio.Future[None]]] = []
        self._closed = False

    async def until(self, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
        if self._closed:
            raise LinkLost(f"{what}: link closed")
        if condition():
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        entry = (condition, fut)
        self._waiting.append(entry)
        try:
            await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise CommandTimeout(f"{what}: not reached within {timeout_s:g} s") from None
        finally:
            with contextlib.suppress(ValueError):
                self._waiting.remove(entry)

    def check(self) -> None:
        for condition, fut in list(self._waiting):
            if not fut.done() and condition():
                fut.set_result(None)

    def fail(self, error: Exception) -> None:
        """End every wait now with ``error`` (link closed or lost)."""
        for _, fut in list(self._waiting):
            if not fut.done():
                fut.set_exception(error)

    def close(self) -> None:
        self._closed = True
        self.fail(LinkLost("link closed"))
