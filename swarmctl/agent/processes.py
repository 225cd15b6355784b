"""``swarmctl launch --processes K``: a fleet's agents spread over K processes.

One process holds one GIL: past ~50 agents the force loops of a one-process fleet run
late and the setpoint streams thin out (BENCHMARKS.md). K processes, each a ``launch`` of
a slice of the ids with its own shared Zenoh session, use the machine's cores. The parent
only supervises: it starts the slices, waits until every one reports its agents built
(a start-up error in any slice stops them all and is the one line the operator sees),
passes a stop on (SIGINT, SIGTERM, SIGHUP) as SIGTERM so every drone is held, and reports
a slice that dies (its drones' autopilots then act on their own offboard-loss failsafes)
while the others fly on. The slices ignore the terminal's Ctrl-C until their agents'
loop takes the signals over (no traceback from a child still importing), and die with
the parent's death as with a SIGTERM (no slice flies on unsupervised).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import time
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from swarmctl.agent.launch import AgentsFailed, LaunchError, link_settings
from swarmctl.config import Config
from swarmctl.gossip.session import (
    SessionError,
    ZenohOptions,
    check_unsigned_states,
    command_key,
    fleet_key,
)
from swarmctl.vehicle.link import open_link

_log = logging.getLogger(__name__)
START_TIMEOUT_S = 180.0  # a cold kernel cache compiles for a minute or more per process
STOP_TIMEOUT_S = 20.0  # hold every airborne drone (3 s) and close links and sessions


def default_processes(agents: int) -> int:
    """One process per core this process may use (affinity, and a cgroup's CPU quota in a
    container), never more than agents."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    with contextlib.suppress(OSError, ValueError, IndexError):
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            cores = min(cores or 1, max(1, int(int(quota) / int(period))))
    return max(1, min(agents, cores or 1))


def slices(count: int, parts: int) -> list[range]:
    """``range(count)`` cut into ``parts`` contiguous pieces of nearly equal size."""
    base, extra = divmod(count, parts)
    out, start = [], 0
    for i in range(parts):
        size = base + (1 if i < extra else 0)
        out.append(range(start, start + size))
        start += size
    return out


@dataclass
class _Slice:
    ids: list[int]
    process: BaseProcess
    ready: multiprocessing.connection.Connection
    up: bool = False

    @property
    def name(self) -> str:
        first, last = self.ids[0], self.ids[-1]
        return f"agents {first}-{last}" if last != first else f"agent {first}"

    def ended(self) -> str:
        code = self.process.exitcode
        if code is not None and code < 0:
            with contextlib.suppress(ValueError):
                return f"killed by {signal.Signals(-code).name}"
        return f"exit code {code}"


def _run_slice(
    config: Config,
    ids: list[int],
    vehicles: list[str],
    zenoh: ZenohOptions,
    log_json: bool,
    ready: multiprocessing.connection.Connection,
) -> None:
    """A child: ``launch`` its slice; tell the parent once its agents are built, or why not."""
    import asyncio

    from swarmctl.agent.launch import launch
    from swarmctl.logs import setup_logging

    _die_with_parent()
    setup_logging(as_json=log_json)
    try:
        asyncio.run(
            launch(config, ids, vehicles, zenoh, ready=lambda: ready.send(("ready",)), freeze=True)
        )
    except SessionError as err:
        ready.send(("error", str(err)))
        raise SystemExit(2) from None
    except AgentsFailed as err:
        _log.error("%s", err)
        raise SystemExit(1) from None
    except KeyboardInterrupt:  # a Ctrl-C before the loop took over its signals
        raise SystemExit(130) from None


def _die_with_parent() -> None:
    """A SIGTERM (hold the drones, stop) when the parent dies, however it dies (Linux)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() == 1:  # the parent was already gone
        os.kill(os.getpid(), signal.SIGTERM)


_PR_SET_PDEATHSIG = 1


def launch_processes(
    config: Config,
    ids: Sequence[int],
    vehicles: Sequence[str],
    zenoh: ZenohOptions,
    processes: int,
    log_json: bool = False,
) -> None:
    """Run the agents in ``processes`` child processes until SIGINT/SIGTERM."""
    fleet_key(config)  # what the operator can get wrong, checked before anything starts
    command_key(config, private=False)
    check_unsigned_states(config, zenoh)
    settings = link_settings(config)
    try:
        for vehicle in vehicles:
            open_link(vehicle, settings)
    except ValueError as err:
        raise LaunchError(str(err)) from None
    received: list[int] = []

    def on_signal(number: int, _frame: object) -> None:
        received.append(number)

    handlers = {s: signal.signal(s, on_signal) for s in _SIGNALS}
    context = multiprocessing.get_context("spawn")  # no forked zenoh runtime or event loop
    parts: list[_Slice] = []
    try:
        for part in slices(len(ids), min(processes, len(ids))):
            mine, theirs = context.Pipe(duplex=False)
            args = ([ids[i] for i in part], [vehicles[i] for i in part])
            process = context.Process(
                target=_run_slice, args=(config, *args, zenoh, log_json, theirs), daemon=False
            )
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited until the loop takes over
            try:
                process.start()
            finally:
                signal.signal(signal.SIGINT, on_signal)
            theirs.close()
            parts.append(_Slice(args[0], process, mine))
        _wait_until_up(parts, received)
        if not received:
            _log.info("%d agents running in %d processes", len(ids), len(parts))
            _supervise(parts, received)
    finally:
        _stop(parts)
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _wait_until_up(parts: list[_Slice], received: list[int]) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while not received and not all(p.up for p in parts):
        left = deadline - time.monotonic()
        if left <= 0:
            late = ", ".join(p.name for p in parts if not p.up)
            raise LaunchError(f"{late}: not started within {START_TIMEOUT_S:g} s")
        waiting = [p for p in parts if not p.up]
        events: list[Any] = [p.ready for p in waiting] + [p.process.sentinel for p in waiting]
        multiprocessing.connection.wait(events, timeout=min(left, 0.5))
        if received:  # a stop asked for while starting: not a failure of the slices
            return
        for p in waiting:
            message = _poll(p.ready)
            if message is not None and message[0] == "error":
                raise LaunchError(message[1])
            if message is not None:
                p.up = True
                _log.info("%s: process %d up", p.name, p.process.pid)
            elif not p.process.is_alive():
                failed = f"{p.name}: the process ended at start ({p.ended()}); see the log"
                raise LaunchError(failed) if p.process.exitcode == 2 else AgentsFailed(failed)


def _poll(conn: multiprocessing.connection.Connection) -> tuple[str, ...] | None:
    try:
        return conn.recv() if conn.poll() else None
    except (EOFError, OSError):
        return None


def _supervise(parts: list[_Slice], received: list[int]) -> None:
    """Until a signal: report each slice that ends; all gone is a failure (exit 1)."""
    running = list(parts)
    while running and not received:
        multiprocessing.connection.wait([p.process.sentinel for p in running], timeout=0.5)
        if received:  # they end because they were told to: nothing to report
            break
        for p in [p for p in running if not p.process.is_alive()]:
            running.remove(p)
            _log.error(
                "%s (process %d) ended: %s; their autopilots' offboard-loss failsafes act, "
                "%d of %d processes fly on", p.name, p.process.pid, p.ended(), len(running),
                len(parts),
            )  # fmt: skip
    if not running and not received:
        raise AgentsFailed(f"all {len(parts)} agent processes ended; see the log for why")


def _stop(parts: list[_Slice]) -> None:
    """Pass the stop on as SIGTERM (a slice flying holds its airborne drones; one still
    starting just ends), then wait; kill stragglers."""
    for p in parts:
        if p.process.is_alive():
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.process.pid, signal.SIGTERM)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for p in parts:
        p.process.join(max(0.0, deadline - time.monotonic()))
        if p.process.is_alive():
            _log.error("%s (process %d) did not stop: killed", p.name, p.process.pid)
            p.process.kill()
            p.process.join(5.0)
        p.ready.close()


def fly(
    config: Config,
    ids: Sequence[int],
    vehicles: Sequence[str],
    zenoh: ZenohOptions,
    processes: int = 1,
    log_json: bool = False,
) -> None:
    """``swarmctl agent`` and ``launch``: the agents until SIGINT/SIGTERM/SIGHUP, in this
    process or spread over ``processes`` (SessionError: the operator's to fix;
    AgentsFailed: they all ended by themselves)."""
    if processes > 1:
        launch_processes(config, ids, vehicles, zenoh, processes, log_json)
        return
    import asyncio

    from swarmctl.agent.launch import launch

    asyncio.run(launch(config, ids, vehicles, zenoh, freeze=True))
