"""The flight operations: their vehicle I/O, and the one task that runs them.

Each script only talks to the vehicle link (with its waits, retries and deadlines) and
returns or raises; what follows from its end (the phase, a hold and its reason, a retry)
is ``decide``'s, from the ``OpDone`` that ``Operations`` reports.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from typing import NamedTuple, Protocol

from swarmctl.agent.custody import CustodyFile
from swarmctl.agent.decide import Connection, Op, OpDone, Running
from swarmctl.agent.phases import Phase
from swarmctl.agent.settings import AgentSettings
from swarmctl.config import Config
from swarmctl.vehicle.link import VehicleLink
from swarmctl.vehicle.types import CommandDenied, FlightMode, NotReady, Telemetry, VehicleError

BEST_EFFORT_S = 5.0  # deadline of closing a link that may not answer


class Refused(Exception):
    """An operation this agent will not do now (the reason goes to the Ack)."""


class Agent(Protocol):
    """What the operations use of the agent's shell (runtime.Agent): its link, settings,
    clocks, log and error count, and its phase for an answer's text."""

    node_id: int
    link: VehicleLink
    settings: AgentSettings
    config: Config
    errors: int
    custody: CustodyFile

    @property
    def phase(self) -> Phase: ...

    def now(self) -> float: ...
    def mono(self) -> float: ...
    def reopen_link(self) -> None: ...
    def event(self, what: str, once_per: str | None = None, **fields: object) -> None: ...
    def warn(self, what: str, **fields: object) -> None: ...


class Connected(NamedTuple):
    """A connect's end: the snapshot that shows the vehicle's mode, and what else it
    learnt (the autopilot's failsafe, the previous agent's custody)."""

    latest: Telemetry | None
    connection: Connection


async def connect(agent: Agent) -> Connected:
    """Until the vehicle is heard and ready; its mode and its failsafe's state."""
    s = agent.settings
    while True:
        try:
            await agent.link.connect(s.connect_timeout_s)
            break
        except VehicleError as err:
            agent.event("vehicle not heard", once_per="connect", error=str(err))
            with contextlib.suppress(Exception):
                await asyncio.wait_for(agent.link.close(), BEST_EFFORT_S)
            agent.reopen_link()  # a link that failed to connect is not reused
            await asyncio.sleep(s.reconnect_s)
    failsafe = await check_autopilot_failsafe(agent)
    while True:
        try:
            await agent.link.wait_ready(s.ready_timeout_s)
            break
        except NotReady as err:
            agent.event("vehicle not ready", once_per="ready", error=str(err))
            await asyncio.sleep(s.reconnect_s)
    latest = await known_mode(agent)
    custody = agent.custody.load(agent.link)
    return Connected(latest, Connection(failsafe, agent.link.loss_hold, custody))


async def known_mode(agent: Agent, timeout_s: float = 5.0) -> Telemetry | None:
    """The newest snapshot once it carries the vehicle's mode (a rejoin decides on it: an
    unknown mode must not be taken for a pilot's), or the newest at the deadline."""
    deadline = agent.mono() + timeout_s
    while agent.mono() < deadline:
        tel = agent.link.latest
        if tel is not None and tel.mode is not FlightMode.UNKNOWN:
            return tel
        await asyncio.sleep(0.1)
    return agent.link.latest


async def check_autopilot_failsafe(agent: Agent) -> str:
    """Set (or only read, with ``link.autopilot_failsafe: verify`` or ``ignore``) the
    autopilot's own timeouts that stop the drone when this agent dies; say loudly what is
    not as wanted, and return it ('' when all is: ``decide`` refuses a take-off else)."""
    apply = agent.config.link.autopilot_failsafe == "set"
    try:
        checks = await agent.link.ensure_failsafe(apply)
    except VehicleError as err:
        agent.warn("autopilot failsafe not checked", error=str(err))
        return f"autopilot failsafe not checked ({err})"
    bad = [c.describe() for c in checks if not c.ok]
    if bad:
        problems = "; ".join(bad)
        agent.warn(
            "autopilot failsafe NOT as this agent needs it: a dead agent may leave the drone"
            " flying its last setpoint", problems=problems,
        )  # fmt: skip
        return f"autopilot failsafe not as needed: {problems}"
    if checks:
        agent.event("autopilot failsafe", params=", ".join(c.describe() for c in checks))
    return ""


async def arm_with_retries(agent: Agent) -> None:
    """Arm, retrying a refusal (an EKF still settling, "Arm: Need Position Estimate") every
    ``reconnect_s`` for ``arm_timeout_s``; then the last refusal, with its reason."""
    deadline = agent.mono() + agent.settings.arm_timeout_s
    while True:
        try:
            await agent.link.arm()
            return
        except CommandDenied as refused:
            if agent.mono() + agent.settings.reconnect_s > deadline:
                waited = agent.settings.arm_timeout_s
                raise Refused(f"arming refused for {waited:g} s: {refused}") from None
            agent.event("arming refused: trying again", once_per="arm", reason=str(refused))
            await asyncio.sleep(agent.settings.reconnect_s)


async def takeoff(agent: Agent) -> None:
    """Arm (retried while refused) and climb to the drone's layer (``decide`` then starts
    the entry into velocity control)."""
    await arm_with_retries(agent)
    await agent.link.takeoff(agent.settings.layer_altitude(agent.node_id))


async def release(agent: Agent) -> None:
    """Close a silent link (its stream stops: the autopilot's failsafe acts even if it
    still hears us); the next connect gets a fresh one."""
    with contextlib.suppress(Exception):
        await asyncio.wait_for(agent.link.close(), BEST_EFFORT_S)
    agent.reopen_link()


def scripts(agent: Agent) -> dict[Op, Callable[[], Awaitable[object]]]:
    link = agent.link
    return {
        Op.CONNECT: lambda: connect(agent),
        Op.TAKEOFF: lambda: takeoff(agent),
        Op.DISARM: link.disarm,
        Op.RESUME: link.set_guided,
        Op.HOLD: link.hold,
        Op.LAND: link.land,
        Op.RTL: link.rtl,
        Op.RELEASE: lambda: release(agent),
    }


class Operations:
    """The one flight operation under way, as a task: started and cancelled as ``decide``
    says, its end (done, failed, cancelled) reported back through ``report``."""

    def __init__(self, agent: Agent, report: Callable[[OpDone], object]) -> None:
        self._agent, self._report = agent, report
        self.task: asyncio.Task[tuple[bool, str]] | None = None
        self._seq = 0  # the running one's Running.seq

    def start(self, running: Running) -> None:
        """Run ``running``: a different one still running is cancelled (unless it is the
        one that just ended and started this), the same one joined."""
        if self.task is not None and not self.task.done():
            if self._seq == running.seq:
                return
            if self.task is not asyncio.current_task():
                self.task.cancel()
        self._seq = running.seq
        self.task = asyncio.get_running_loop().create_task(self._run(running))

    def cancel(self) -> None:
        if self.task is not None:
            self.task.cancel()

    async def close(self) -> None:
        """Cancel the one running, and wait for it to end."""
        if self.task is not None:
            self.task.cancel()
            await asyncio.gather(self.task, return_exceptions=True)

    async def _run(self, running: Running) -> tuple[bool, str]:
        """One operation's script, reported to ``decide`` however it ends."""
        op = running.op
        script = scripts(self._agent)[op]
        try:
            result = await script()
        except asyncio.CancelledError:
            self._ended(running, ok=False, cancelled=True)
            raise
        except (VehicleError, Refused) as err:
            reason = str(err)
        except Exception as err:  # a bug: answer and log it, do not lose it in a task
            reason = f"{type(err).__name__}: {err}"
            self._agent.errors += 1
        else:
            if isinstance(result, Connected):
                self._ended(running, ok=True, latest=result.latest, connection=result.connection)
            else:
                self._ended(running, ok=True)
            return True, f"{op.value}: {self._agent.phase.value}"
        self._ended(running, ok=False, reason=reason)
        return False, f"{op.value}: {reason}"

    def _ended(self, running: Running, ok: bool, reason: str = "", cancelled: bool = False,
               latest: Telemetry | None = None,
               connection: Connection | None = None) -> None:  # fmt: skip
        a = self._agent
        self._report(OpDone(
            seq=running.seq, op=running.op, now=a.now(), mono=a.mono(), ok=ok, reason=reason,
            cancelled=cancelled, latest=latest if latest is not None else a.link.latest,
            connection=connection,
        ))  # fmt: skip
