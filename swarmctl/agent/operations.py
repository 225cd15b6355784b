"""Flight operations and commands of one agent, one operation at a time.

An operation (connect, take off, hold, resume, land, RTL, release the link) runs as the
agent's single ``op`` task; a new one cancels a different running one (a land command
overrides a takeoff), the same one is joined. A failure is logged once, answered in the
command's Ack, and keeps the supervisor from starting failsafe operations for
``reconnect_s``. Every command is idempotent: asking for the state the drone is in is
answered "ok, already ...".
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING

from swarmctl.agent.control import role_of
from swarmctl.agent.phases import AIRBORNE, VF_PHASES, Phase
from swarmctl.gossip.messages import Ack, Action, Command
from swarmctl.vehicle.types import (
    CommandDenied,
    FlightMode,
    LandedState,
    NotReady,
    Telemetry,
    VehicleError,
)

if TYPE_CHECKING:
    from swarmctl.agent.runtime import Agent

Operation = Callable[..., Awaitable[None]]
BEST_EFFORT_S = 5.0  # deadline of the clean-up commands after a failed takeoff


class Refused(Exception):
    """An operation this agent will not do now (the reason goes to the Ack)."""


def start(agent: Agent, op: Operation, **kw: object) -> asyncio.Task[tuple[bool, str]]:
    name = op.__name__
    if agent.op is not None and not agent.op.done():
        if agent.op_name == name:
            return agent.op
        agent.op.cancel()
    agent.op_name = name
    agent.op = asyncio.get_running_loop().create_task(_run(agent, op, name, kw))
    return agent.op


async def _run(agent: Agent, op: Operation, name: str, kw: dict) -> tuple[bool, str]:
    try:
        await op(agent, **kw)
    except (VehicleError, Refused) as err:
        reason = str(err)
    except Exception as err:  # a bug: answer and log it, do not lose it in a task
        reason = f"{type(err).__name__}: {err}"
        agent.errors += 1
    else:
        return True, f"{name}: {agent.phase.value}"
    agent.retry_at = agent.mono() + agent.settings.reconnect_s
    agent.event("operation failed", once_per=f"op {name}", operation=name, error=reason)
    return False, f"{name}: {reason}"


# --- operations -------------------------------------------------------------------------
async def connect(agent: Agent) -> None:
    """Until the vehicle is heard and ready; then take up what it is doing."""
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
    await check_autopilot_failsafe(agent)
    while True:
        try:
            await agent.link.wait_ready(s.ready_timeout_s)
            break
        except NotReady as err:
            agent.event("vehicle not ready", once_per="ready", error=str(err))
            await asyncio.sleep(s.reconnect_s)
    agent.gossip.set_present(True)
    tel = await known_mode(agent)
    phase = vehicle_phase(tel) if tel is not None else Phase.ON_GROUND
    if phase is None:
        agent.event("vehicle already airborne: rejoining")
        await resume(agent)
    else:
        agent.set_phase(phase)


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


async def check_autopilot_failsafe(agent: Agent) -> None:
    """Set (or only read, with ``link.autopilot_failsafe: verify``) the autopilot's own
    timeouts that stop the drone when this agent dies; say loudly what is not as wanted."""
    apply = agent.config.link.autopilot_failsafe == "set"
    try:
        checks = await agent.link.ensure_failsafe(apply)
    except VehicleError as err:
        agent.warn("autopilot failsafe not checked", error=str(err))
        return
    bad = [c.describe() for c in checks if not c.ok]
    if bad:
        agent.warn(
            "autopilot failsafe NOT as this agent needs it: a dead agent may leave the drone"
            " flying its last setpoint", problems="; ".join(bad),
        )  # fmt: skip
    elif checks:
        agent.event("autopilot failsafe", params=", ".join(c.describe() for c in checks))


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
    """Arm (retried while refused) and climb to the drone's layer, then join. Only a drone
    that left the ground counts as taken off (``took_off``): a refused arm leaves it
    waiting on the ground, and ``auto_takeoff`` tries again."""
    if agent.gossip.duplicate_id:
        raise Refused(f"another node announces id {agent.node_id}: not taking off")
    agent.set_phase(Phase.TAKING_OFF)
    link = agent.link
    try:
        await arm_with_retries(agent)
        await link.takeoff(agent.settings.layer_altitude(agent.node_id))
        agent.took_off = True
        await resume(agent)
    except BaseException as err:
        tel = link.latest
        cancelled = isinstance(err, asyncio.CancelledError)
        if tel is not None and is_airborne(tel):
            # up, but not (yet) in velocity control: hover; the supervisor enters it again
            agent.took_off = True
            agent.hold_reason = "takeoff failed"
            agent.set_phase(Phase.HOLDING)
            if not cancelled:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(link.hold(), BEST_EFFORT_S)
        else:
            agent.set_phase(Phase.ON_GROUND)
            if not cancelled:
                with contextlib.suppress(Exception):  # do not leave it armed on the ground
                    await asyncio.wait_for(link.disarm(), BEST_EFFORT_S)
        raise


async def resume(agent: Agent) -> None:
    """Enter velocity control and (re)join the channel, keeping the centre it had."""
    await agent.link.set_guided()
    tel = agent.link.latest
    if agent.centre is None and tel is not None:
        agent.centre = (tel.position.east_m, tel.position.north_m)
    agent.hold_reason = ""
    agent.held_isolated_at = None
    agent.heard_at = agent.now()
    # the root-loss grace runs from here: not while it waited on the ground or held
    agent.membership.joined_at = max(agent.membership.joined_at, agent.heard_at)
    agent.set_phase(Phase.JOINING)


async def _leave_velocity_control(
    agent: Agent, command: Callable[[], Awaitable[None]], phase: Phase
) -> None:
    agent.stopping = True  # no VF setpoint while the mode changes
    try:
        await command()
    finally:
        agent.stopping = False
    agent.set_phase(phase)


async def hold(agent: Agent, reason: str = "command") -> None:
    await _leave_velocity_control(agent, agent.link.hold, Phase.HOLDING)
    agent.hold_reason = reason
    agent.held_isolated_at = agent.now() if reason == "isolated" else None


async def land(agent: Agent) -> None:
    await _leave_velocity_control(agent, agent.link.land, Phase.LANDING)


async def rtl(agent: Agent) -> None:
    await _leave_velocity_control(agent, agent.link.rtl, Phase.RETURNING)


async def release(agent: Agent) -> None:
    """Close a silent link (its stream stops: the autopilot's failsafe acts even if it
    still hears us) and connect afresh."""
    with contextlib.suppress(Exception):
        await asyncio.wait_for(agent.link.close(), BEST_EFFORT_S)
    agent.reopen_link()
    agent.set_phase(Phase.CONNECTING)


def is_airborne(tel: Telemetry) -> bool:
    if tel.landed is LandedState.UNKNOWN:
        return tel.altitude_rel_m > 2.0
    return tel.landed is not LandedState.ON_GROUND


def chosen_by_failsafe(tel: Telemetry) -> bool:
    """The autopilot's failsafe, not a pilot, put the vehicle in this hold or stick mode:
    the autopilot says a failsafe acts (PX4: system status CRITICAL), or it is a stick mode
    with no transmitter heard (PX4's offboard-loss Position mode with COM_OBL_RC_ACT=0 and
    no RC: nobody is flying it, and it sinks)."""
    if tel.mode not in (FlightMode.HOLD, FlightMode.MANUAL):
        return False
    return tel.failsafe or (tel.mode is FlightMode.MANUAL and tel.rc_link is False)


def vehicle_phase(tel: Telemetry) -> Phase | None:
    """What a (re)connected vehicle is doing, as a phase; None: take control back (it is
    in GUIDED/OFFBOARD or in a hold, the agent's or the autopilot's failsafe's, or in a
    stick mode a failsafe chose). A pilot's mode, or an RTL or landing the autopilot
    chose, is left alone."""
    if not is_airborne(tel):
        return Phase.ON_GROUND
    if tel.mode in (FlightMode.GUIDED, FlightMode.HOLD) or chosen_by_failsafe(tel):
        return None
    return {FlightMode.RTL: Phase.RETURNING, FlightMode.LAND: Phase.LANDING}.get(
        tel.mode, Phase.PILOT
    )


def adopt_vehicle_state(agent: Agent, reason: str = "link restored") -> None:
    """After the link came back (or a failsafe of the autopilot took the vehicle from a
    live agent): rejoin, or follow what the vehicle does."""
    tel = agent.link.latest
    phase = vehicle_phase(tel) if tel is not None else Phase.ON_GROUND
    if phase is None:
        agent.set_phase(Phase.HOLDING)
        agent.hold_reason = reason
        start(agent, resume)
    else:
        agent.set_phase(phase)


FLIGHT: dict[Action, Operation] = {
    Action.TAKEOFF: takeoff,
    Action.HOLD: hold,
    Action.RESUME: resume,
    Action.LAND: land,
    Action.RTL: rtl,
}


# --- commands ---------------------------------------------------------------------------
async def handle_command(agent: Agent, cmd: Command) -> Ack:
    me, m = agent.node_id, agent.membership
    if cmd.action is Action.RELOCATE:
        if cmd.point is None:
            return Ack(cmd.id, me, False, "no point given")
        if not m.is_root:
            return Ack(cmd.id, me, False, f"not the root of channel {m.channel}")
        if not agent.inside_fence(cmd.point):
            return Ack(cmd.id, me, False, f"target {cmd.point} is outside the geofence")
        m.relocate(cmd.point)
        agent.event("relocating", target=cmd.point)
        return Ack(cmd.id, me, True, f"relocating channel {m.channel}")
    if cmd.action in (Action.SET_CHANNEL, Action.MERGE_INTO):
        if cmd.channel is None:
            return Ack(cmd.id, me, False, "no channel given")
        m.take_channel(cmd.channel, agent.now())
        agent.event("channel", channel=m.channel, root=m.is_root)
        return Ack(cmd.id, me, True, f"channel {m.channel} as {role_of(m.is_root).value}")
    answer = already(agent, cmd.action)
    if answer is not None:
        return Ack(cmd.id, me, *answer)
    op = start(agent, FLIGHT[cmd.action])
    await asyncio.wait({op}, timeout=agent.config.gossip.command_timeout_s * 0.75)
    if not op.done():
        return Ack(cmd.id, me, True, f"{cmd.action.value} in progress")
    if op.cancelled():
        return Ack(cmd.id, me, False, f"{cmd.action.value} replaced by a newer operation")
    return Ack(cmd.id, me, *op.result())


def already(agent: Agent, action: Action) -> tuple[bool, str] | None:
    """The answer when the action needs no operation (done already, or impossible now)."""
    phase, airborne = agent.phase, agent.phase in AIRBORNE
    if agent.op is not None and not agent.op.done() and agent.op_name == FLIGHT[action].__name__:
        return None  # the same operation again: wait on it
    if phase in (Phase.CONNECTING, Phase.LINK_LOST):
        return False, f"vehicle not available ({phase.value})"
    if action is Action.TAKEOFF:
        if airborne or phase is Phase.TAKING_OFF:
            return True, f"already airborne ({phase.value})"
        if agent.gossip.duplicate_id:
            return False, f"another node announces id {agent.node_id}: not taking off"
        return None
    if not airborne and phase is not Phase.TAKING_OFF:
        if action is Action.LAND:
            return True, "already on the ground"
        return False, f"on the ground: send {Action.TAKEOFF.value} first"
    done = {
        Action.HOLD: phase is Phase.HOLDING and agent.hold_reason == "command",
        Action.RESUME: phase in VF_PHASES,
        Action.LAND: phase is Phase.LANDING,
        Action.RTL: phase is Phase.RETURNING,
    }
    if done[action]:
        return True, f"already {phase.value}"
    if action is Action.RESUME and agent.leaving:
        return False, "leaving the network (low battery)"
    return None
