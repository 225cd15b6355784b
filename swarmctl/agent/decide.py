"""The agent's decisions as one pure transition function: ``decide(state, event, rules)``.

Everything the agent decides (its phase, its holds and why, which flight operation runs,
the failsafes of SPEC 6, the answers to commands, whether it flies the VF step and joins
an older network it meets) is a function of an immutable ``AgentState`` and one input: a
``Sense`` of the vehicle and the network (every supervisor tick), a ``Period`` (the
force loop's turn, every dT_m), an ``OpDone`` (an operation ended), or a ``CommandIn``.
It returns the next state and the actions the shell must perform (start or cancel an
operation, withdraw or announce its presence, elect a root, change channel, step, answer
a command, log). No I/O, no clock (times come in the inputs), no hidden fields: the
shell (``runtime.Agent``) gathers inputs and performs actions, nothing else, and its
network membership changes only by performing them.

Every phase change goes through ``TRANSITIONS``, the table docs/agent.md's diagram is
checked against (tests/unit/agent/test_decide.py).
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field, replace

from swarmctl.agent.phases import AIRBORNE, HANDS_OFF, VF_PHASES, Custody, Phase
from swarmctl.agent.settings import AgentSettings
from swarmctl.agent.whose import (
    AUTOPILOT_FLIES,
    battery_low,
    found_phase,
    is_airborne,
    own_stall,
    theirs,
)
from swarmctl.gossip.messages import Action as Ask
from swarmctl.gossip.messages import Role
from swarmctl.vehicle.types import FlightMode, LandedState, LossHold, Telemetry


class Hold(enum.StrEnum):
    """Why the drone holds."""

    COMMAND = "command"
    ISOLATED = "isolated"
    TAKEOFF_FAILED = "takeoff failed"  # up, but its entry into velocity control failed
    LINK_RESTORED = "link restored"
    STALLED = "own stall"  # the autopilot's offboard-loss hold that this agent's silence caused


# holds the agent entered on its way (back) into velocity control: retried until it is in
REJOIN_HOLDS = frozenset({Hold.TAKEOFF_FAILED, Hold.LINK_RESTORED, Hold.STALLED})
# the modes such a hold may show (the take-off's, the hold's, the one it is entering)
ENTRY_MODES = frozenset({FlightMode.HOLD, FlightMode.GUIDED, FlightMode.TAKEOFF})


class Op(enum.StrEnum):
    """The flight operations, one at a time (the shell runs each as a task)."""

    CONNECT = "connect"
    TAKEOFF = "takeoff"  # arm (retried while refused) and climb; then RESUME enters GUIDED
    DISARM = "disarm"  # after a take-off that failed on the ground: never left armed
    HOLD = "hold"
    RESUME = "resume"
    LAND = "land"
    RTL = "rtl"
    RELEASE = "release"


# operations that take the drone out of velocity control: no VF setpoint while they run
LEAVING_VF = frozenset({Op.HOLD, Op.LAND, Op.RTL})
FLIGHT = {Ask.TAKEOFF: Op.TAKEOFF, Ask.HOLD: Op.HOLD, Ask.RESUME: Op.RESUME,
          Ask.LAND: Op.LAND, Ask.RTL: Op.RTL}  # fmt: skip

# every phase change the agent makes, and why: docs/agent.md's diagram is this table
TRANSITIONS: dict[tuple[Phase, Phase], str] = {
    (Phase.CONNECTING, Phase.ON_GROUND): "heartbeat, ready, on the ground",
    (Phase.CONNECTING, Phase.JOINING): "ready, airborne in GUIDED/OFFBOARD, or in a hold of"
    " its own or the loss hold its death caused: rejoin",
    (Phase.CONNECTING, Phase.HOLDING): "ready, airborne in the hold an operator commanded",
    (Phase.CONNECTING, Phase.PILOT): "ready, airborne in a mode someone else chose",
    (Phase.CONNECTING, Phase.AUTOPILOT_FAILSAFE): "ready, airborne, a failsafe of the"
    " autopilot acting",
    (Phase.CONNECTING, Phase.RETURNING): "ready, airborne in an RTL",
    (Phase.CONNECTING, Phase.LANDING): "ready, airborne landing",
    (Phase.ON_GROUND, Phase.TAKING_OFF): "takeoff command or auto_takeoff",
    (Phase.TAKING_OFF, Phase.JOINING): "armed, climbed to its layer, in GUIDED/OFFBOARD",
    (Phase.TAKING_OFF, Phase.ON_GROUND): "arm refused or take-off failed on the ground",
    (Phase.TAKING_OFF, Phase.HOLDING): "airborne, but GUIDED/OFFBOARD refused (hover, retry)"
    " or a hold command",
    (Phase.TAKING_OFF, Phase.PILOT): "a pilot took the vehicle during the take-off",
    (Phase.JOINING, Phase.MONITORING): "its root's beacon heard (a root: at once)",
    (Phase.JOINING, Phase.HOLDING): "hold command, isolated, its own stall's hold (taken back)",
    (Phase.MONITORING, Phase.HOLDING): "hold command, isolated, its own stall's hold (taken back)",
    (Phase.HOLDING, Phase.JOINING): "resume, heard again, entry retried",
    (Phase.PILOT, Phase.JOINING): "resume command",
    (Phase.AUTOPILOT_FAILSAFE, Phase.JOINING): "resume command",
    (Phase.RETURNING, Phase.JOINING): "resume command",
    (Phase.LANDING, Phase.JOINING): "resume command",
    (Phase.JOINING, Phase.LANDING): "land command, low battery after 3 refused RTLs",
    (Phase.MONITORING, Phase.LANDING): "land command, low battery after 3 refused RTLs",
    (Phase.HOLDING, Phase.LANDING): "land command, low battery after 3 refused RTLs",
    (Phase.PILOT, Phase.LANDING): "land command",
    (Phase.AUTOPILOT_FAILSAFE, Phase.LANDING): "land command",
    (Phase.RETURNING, Phase.LANDING): "land command",
    (Phase.TAKING_OFF, Phase.LANDING): "land command, the autopilot lands during the take-off",
    (Phase.JOINING, Phase.RETURNING): "rtl command, low battery",
    (Phase.MONITORING, Phase.RETURNING): "rtl command, low battery",
    (Phase.HOLDING, Phase.RETURNING): "rtl command, low battery, isolated for rtl_timeout_s",
    (Phase.PILOT, Phase.RETURNING): "rtl command",
    (Phase.AUTOPILOT_FAILSAFE, Phase.RETURNING): "rtl command",
    (Phase.LANDING, Phase.RETURNING): "rtl command",
    (Phase.TAKING_OFF, Phase.RETURNING): "rtl command, the autopilot's RTL during the take-off",
    (Phase.PILOT, Phase.HOLDING): "hold command",
    (Phase.AUTOPILOT_FAILSAFE, Phase.HOLDING): "hold command",
    (Phase.RETURNING, Phase.HOLDING): "hold command",
    (Phase.LANDING, Phase.HOLDING): "hold command",
    (Phase.JOINING, Phase.PILOT): "mode changed by someone else",
    (Phase.MONITORING, Phase.PILOT): "mode changed by someone else",
    (Phase.HOLDING, Phase.PILOT): "mode changed by someone else",
    (Phase.RETURNING, Phase.PILOT): "mode changed by someone else",
    (Phase.LANDING, Phase.PILOT): "mode changed by someone else",
    **{(p, Phase.AUTOPILOT_FAILSAFE): "the autopilot's own failsafe chose the mode"
       for p in (Phase.JOINING, Phase.MONITORING, Phase.TAKING_OFF, Phase.HOLDING,
                 Phase.RETURNING, Phase.LANDING, Phase.PILOT)},
    **{(p, Phase.ON_GROUND): "disarmed on the ground" for p in Phase if p in AIRBORNE},
    # (connecting, the connect operation itself waits for the vehicle)
    **{(p, Phase.LINK_LOST): "vehicle silent" for p in Phase
       if p not in (Phase.LINK_LOST, Phase.CONNECTING)},
    (Phase.LINK_LOST, Phase.ON_GROUND): "heard again, on the ground",
    (Phase.LINK_LOST, Phase.HOLDING): "heard again, in GUIDED/OFFBOARD or a hold of its own:"
    " rejoin (a commanded one: it stays)",
    (Phase.LINK_LOST, Phase.PILOT): "heard again, in a mode someone else chose",
    (Phase.LINK_LOST, Phase.AUTOPILOT_FAILSAFE): "heard again, a failsafe of the autopilot"
    " acting",
    (Phase.AUTOPILOT_FAILSAFE, Phase.PILOT): "the autopilot's failsafe ended, someone else"
    " flies it",
    (Phase.LINK_LOST, Phase.RETURNING): "heard again, in an RTL",
    (Phase.LINK_LOST, Phase.LANDING): "heard again, landing",
    (Phase.LINK_LOST, Phase.CONNECTING): "silent for link_release_s: a fresh link",
}


@dataclass(frozen=True)
class Rules:
    """What the decisions depend on besides the state: the agent's settings."""

    node_id: int
    settings: AgentSettings
    fleet_size: int | None  # drones in the fleet (1: never isolated); None: not configured
    # link.autopilot_failsafe: ignore: take off even when the autopilot's own failsafe is
    # not as needed (warned at every take-off); else such a take-off is refused
    ignore_failsafe: bool = False


@dataclass(frozen=True)
class Running:
    """The operation under way; ``seq`` tells its end from a replaced one's."""

    op: Op
    seq: int
    hold: Hold = Hold.COMMAND  # the reason a HOLD operation holds for


@dataclass(frozen=True)
class AgentState:
    phase: Phase = Phase.CONNECTING
    phase_at: float = 0.0  # monotonic time of the last phase change
    hold: Hold | None = None  # why it holds, while HOLDING (a hold under way: Running.hold)
    running: Running | None = None
    op_seq: int = 0
    took_off: bool = False  # auto_takeoff acts once: a drone that landed stays landed
    # what keeps the autopilot's own failsafe (its offboard/guided timeouts, checked at
    # every connect) from being as needed; '' when it is: no take-off while it is not
    failsafe: str = ""
    leaving: bool = False  # battery low: announced, then RTL
    leave_at: float | None = None  # shared clock: RTL from then on
    rtl_tries: int = 0
    heard_at: float = 0.0  # shared clock: last time it heard its root or its channel
    held_isolated_at: float | None = None
    retry_at: float = -math.inf  # monotonic: no failsafe operation before this
    lost_at: float | None = None  # monotonic: the vehicle went silent
    back_at: float | None = None  # monotonic: heard again since
    custody: Custody = Custody.NONE  # what it last did with the drone (the shell keeps it on disk)
    loss: LossHold | None = None  # the autopilot's own hold when the setpoints stop
    why: str = ""  # whose the drone is while hands off (PILOT, AUTOPILOT_FAILSAFE)

    @property
    def stopping(self) -> bool:
        """A hold, land or RTL is under way: no VF setpoints meanwhile."""
        return self.running is not None and self.running.op in LEAVING_VF

    @property
    def op(self) -> Op | None:
        return self.running.op if self.running is not None else None


def initial(now: float, mono: float) -> AgentState:
    return AgentState(phase_at=mono, heard_at=now)


# --- inputs ------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Sense:
    """What the shell gathered at a supervisor tick."""

    now: float  # the fleet's shared clock
    mono: float  # the monotonic clock telemetry is stamped with
    tel: Telemetry | None  # fresh and finite, else None
    latest: Telemetry | None  # the newest snapshot however old (a rejoin decides on it)
    link_healthy: bool  # heartbeats arrive
    streaming: bool  # the setpoint stream runs (the vehicle is in GUIDED/OFFBOARD)
    heard_network: bool  # heard its root or a member of its channel (a root: anybody)
    root_known: bool  # a root, or a monitor that heard its root's beacon
    root_lost: bool  # Membership.root_lost: the root is silent or leaving
    others_in_channel: bool  # members of its channel in the network, the lost root aside
    duplicate_id: bool = False  # another node announces this drone's id
    silence_s: float = 0.0  # the setpoint stream's silence before the vehicle left it
    notice: str = ""  # the autopilot's newest warning (why its failsafe acts)


@dataclass(frozen=True)
class Connection:
    """What a connect learnt besides the vehicle's mode: what keeps the autopilot's own
    failsafe from being as needed ('' when it is), where that failsafe leaves the drone,
    and the custody the previous agent of this drone recorded (NONE: none of this boot)."""

    failsafe: str = ""
    loss: LossHold | None = None
    custody: Custody = Custody.NONE


@dataclass(frozen=True, kw_only=True)
class OpDone:
    """An operation ended: done, failed (``reason``) or cancelled (replaced, link lost)."""

    seq: int
    op: Op
    now: float
    mono: float
    ok: bool
    reason: str = ""
    cancelled: bool = False
    latest: Telemetry | None = None  # the vehicle as it was at the end
    connection: Connection | None = None  # a connect's


@dataclass(frozen=True, kw_only=True)
class CommandIn:
    """A verified command (flight, relocation, channel) for this drone."""

    action: Ask
    now: float
    mono: float
    is_root: bool
    channel: int
    point: tuple[float, float] | None = None
    target_channel: int | None = None
    inside_fence: bool = True  # the relocation point is inside the geofence (margin R)
    duplicate_id: bool = False  # another node announces this drone's id


@dataclass(frozen=True, kw_only=True)
class Period:
    """The force loop's turn (every dT_m): may it fly the VF step, and is there an older
    network here to join (``Membership.joins_on_contact``)?"""

    now: float  # the fleet's shared clock
    position_known: bool  # fresh, finite telemetry
    on_ground: bool  # ... that says it is on the ground
    channel: int  # its channel now
    older: int | None = None  # the channel of an older network met here, if any


Input = Sense | OpDone | CommandIn | Period


# --- actions -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Start:
    """Run operation ``op`` (cancelling a different one); ``for_command``: answer with it."""

    running: Running
    for_command: bool = False


@dataclass(frozen=True)
class Cancel:
    """Cancel the running operation (the vehicle went silent)."""


@dataclass(frozen=True)
class Present:
    """Announce (True) or withdraw (False) this drone's liveliness in the network."""

    alive: bool


@dataclass(frozen=True)
class Elect:
    """Its root is lost and other members are heard: elect a new root (Membership.elect)."""


@dataclass(frozen=True)
class Rejoined:
    """Entered velocity control at ``now``: the root-loss grace starts (Membership)."""

    now: float


@dataclass(frozen=True)
class Relocate:
    point: tuple[float, float]
    keep_apart: bool = False  # a split's own relocation: its network stays apart


@dataclass(frozen=True)
class TakeChannel:
    channel: int
    as_root: bool = False  # found it (a split's new root), else join it as a monitor
    split: bool = False  # the operator's split: kept apart from other networks


@dataclass(frozen=True)
class ForgetLattice:
    """On the ground: its network's next flight forms a new lattice (Membership)."""


@dataclass(frozen=True)
class Idle:
    """No VF step this period (not flying it, or no position): no VF velocity."""


@dataclass(frozen=True)
class Step:
    """Fly this period's VF step (the shell's force loop performs it)."""

    now: float


@dataclass(frozen=True)
class Answer:
    ok: bool
    text: str


@dataclass(frozen=True)
class Log:
    what: str
    fields: dict[str, object] = field(default_factory=dict)
    level: int = logging.INFO
    once_per: str | None = None  # at most one such line per LOG_EVERY_S


Do = (Start | Cancel | Present | Elect | Rejoined | Relocate | TakeChannel | ForgetLattice
      | Idle | Step | Answer | Log)  # fmt: skip


ILLEGAL = "bug: a phase change missing from TRANSITIONS"


# --- the transition function -------------------------------------------------------------
def decide(state: AgentState, event: Input, rules: Rules) -> tuple[AgentState, list[Do]]:
    out: list[Do] = []
    if isinstance(event, Sense):
        state = _sense(state, event, rules, out)
    elif isinstance(event, Period):
        state = _period(state, event, rules, out)
    elif isinstance(event, OpDone):
        state = _op_done(state, event, rules, out)
    else:
        state = _command(state, event, rules, out)
    return state, out


def _goto(state: AgentState, phase: Phase, mono: float, out: list[Do]) -> AgentState:
    if phase is state.phase:
        return _keep_custody(state)
    if (state.phase, phase) not in TRANSITIONS:  # a bug: said loudly, the phase kept
        out.append(Log(ILLEGAL, {"old": state.phase.value, "new": phase.value},
                       level=logging.ERROR))  # fmt: skip
        return state
    out.append(Log("phase", {"old": state.phase.value, "new": phase.value}))
    hold = state.hold if phase is Phase.HOLDING else None
    why = state.why if phase in HANDS_OFF else ""
    return _keep_custody(replace(state, phase=phase, phase_at=mono, hold=hold, why=why))


_CUSTODY = {
    Phase.ON_GROUND: Custody.NONE, Phase.TAKING_OFF: Custody.STREAMING,
    Phase.JOINING: Custody.STREAMING, Phase.MONITORING: Custody.STREAMING,
    Phase.RETURNING: Custody.AUTO, Phase.LANDING: Custody.AUTO,
    Phase.PILOT: Custody.RELEASED, Phase.AUTOPILOT_FAILSAFE: Custody.RELEASED,
}  # fmt: skip


def _keep_custody(state: AgentState) -> AgentState:
    """The custody its phase says (unchanged while the vehicle is not heard)."""
    if state.phase is Phase.HOLDING:
        custody = Custody.HELD_FOR_OPERATOR if state.hold is Hold.COMMAND else Custody.HELD
    else:
        custody = _CUSTODY.get(state.phase, state.custody)
    return state if custody is state.custody else replace(state, custody=custody)


def _start(
    state: AgentState, op: Op, mono: float, out: list[Do], hold: Hold = Hold.COMMAND,
    command: bool = False,
) -> AgentState:
    """Start ``op`` (the shell cancels a different one still running), unless the same
    one runs already: then it is joined."""
    if state.running is not None and state.running.op is op:
        if command:
            out.append(Start(state.running, for_command=True))
        return state
    running = Running(op, state.op_seq + 1, hold)
    out.append(Start(running, for_command=command))
    state = replace(state, running=running, op_seq=running.seq)
    if op is Op.TAKEOFF:
        state = _goto(state, Phase.TAKING_OFF, mono, out)
    return state


# --- the supervisor tick -----------------------------------------------------------------
def _sense(state: AgentState, s: Sense, rules: Rules, out: list[Do]) -> AgentState:
    cfg = rules.settings
    busy = state.running is not None
    if s.heard_network:
        state = replace(state, heard_at=max(state.heard_at, s.now))
    if state.phase is Phase.CONNECTING:
        return state if busy else _start(state, Op.CONNECT, s.mono, out)
    if state.phase is Phase.ON_GROUND and cfg.auto_takeoff and not state.took_off:
        if busy or s.mono < state.retry_at:  # a refused takeoff: again after a pause
            return state
        if s.duplicate_id:
            return _failed(state, Op.TAKEOFF, _duplicate(rules.node_id), s.mono, rules, out)
        if (refused := _unsafe_takeoff(state, rules, out)) is not None:
            return _failed(state, Op.TAKEOFF, refused, s.mono, rules, out)
        return _start(state, Op.TAKEOFF, s.mono, out)
    if state.phase is not Phase.LINK_LOST and not s.link_healthy:
        if busy:
            out.append(Cancel())
        out.append(Present(False))
        state = replace(state, running=None, lost_at=s.mono, back_at=None)
        return _goto(state, Phase.LINK_LOST, s.mono, out)
    if state.phase is Phase.LINK_LOST:
        return _while_link_lost(state, s, rules, out)
    tel = s.tel
    if tel is not None and state.phase is Phase.JOINING and s.root_known:
        state = _goto(state, Phase.MONITORING, s.mono, out)
    if tel is None or busy:
        return state
    if state.phase in AIRBORNE and tel.landed is LandedState.ON_GROUND and not tel.armed:
        # before the take-over check: PX4 goes back to OFFBOARD on disarm, which is a
        # landing, not a pilot
        state = replace(state, leaving=state.leaving and battery_low(tel, cfg))
        return _goto(state, Phase.ON_GROUND, s.mono, out)
    if taken_over(state, tel, s.streaming):
        if state.phase in VF_PHASES and own_stall(state.loss, tel, s.silence_s):
            # the autopilot's offboard-loss hold, caused by this agent's own silence
            said = {"mode": tel.mode.value, "silent_s": round(s.silence_s, 2)}
            out.append(Log("the autopilot held after this agent's silence: taking it back", said))
            state = _goto(replace(state, hold=Hold.STALLED), Phase.HOLDING, s.mono, out)
            return _start(state, Op.RESUME, s.mono, out)
        return _hand_off(state, tel, s.notice, s.mono, out)  # someone else has it: never fight
    if state.phase in HANDS_OFF and theirs(tel) is not state.phase:
        return _hand_off(state, tel, s.notice, s.mono, out)  # a failsafe began or ended
    if s.mono < state.retry_at:
        return state
    state = _check_battery(state, tel, s, rules, out)
    state = _check_isolation(state, s, rules, out)
    state = _check_unfinished_rejoin(state, s.mono, out)
    if state.phase in VF_PHASES and s.root_lost and s.others_in_channel:
        # alone, isolation handles it: electing itself would split the channel
        out.append(Elect())
    return state


# --- the force loop's turn ---------------------------------------------------------------
def _period(state: AgentState, p: Period, rules: Rules, out: list[Do]) -> AgentState:
    """Flying the VF scheme with a position: step (after joining the older network met
    here, unless joining is left to the operator); else no VF velocity."""
    if p.on_ground:
        out.append(ForgetLattice())
    if not p.position_known or state.phase not in VF_PHASES:
        out.append(Idle())
        return state
    if p.older is not None and rules.settings.join_on_contact:
        out += [Log("met an older network: joining it", {"channel": p.older, "left": p.channel}),
                TakeChannel(p.older)]  # fmt: skip
    out.append(Step(p.now))
    return state


def taken_over(state: AgentState, tel: Telemetry, streaming: bool) -> bool:
    """The autopilot is in a mode this agent did not put it in (judged on telemetry from
    at least a second after the agent's own last change)."""
    if state.stopping or tel.time_s < state.phase_at + 1.0:
        return False
    if state.phase in VF_PHASES:
        return not streaming
    if state.phase is Phase.HOLDING and state.hold in REJOIN_HOLDS:
        # on its way into velocity control: where a take-off, a failed entry or its own
        # stall left it (known limit: a pilot's hold in these few seconds looks the same)
        return tel.mode not in ENTRY_MODES
    expected = {
        Phase.HOLDING: {FlightMode.HOLD},
        Phase.RETURNING: {FlightMode.RTL, FlightMode.LAND},
        Phase.LANDING: {FlightMode.LAND},
    }.get(state.phase)
    return expected is not None and tel.mode not in expected


def _check_battery(
    state: AgentState, tel: Telemetry, s: Sense, rules: Rules, out: list[Do]
) -> AgentState:
    cfg = rules.settings
    if not battery_low(tel, cfg) or state.phase not in (*VF_PHASES, Phase.HOLDING):
        return state
    if not state.leaving:
        out.append(Log("battery low: leaving the network", {"battery": tel.battery_remaining}))
        return replace(state, leaving=True, leave_at=s.now + cfg.leave_announce_s)
    if state.leave_at is not None and s.now >= state.leave_at:
        # retried (after retry_at) until it is RETURNING; land where it is if RTL keeps
        # being refused (no home, a geofence): an empty battery must not stay up
        tries = state.rtl_tries + 1
        state = replace(state, rtl_tries=tries)
        return _start(state, Op.RTL if tries <= 3 else Op.LAND, s.mono, out)
    return state


def _check_isolation(state: AgentState, s: Sense, rules: Rules, out: list[Do]) -> AgentState:
    cfg = rules.settings
    silent = s.now - state.heard_at
    if state.phase in VF_PHASES and silent > cfg.isolation_timeout_s:
        if rules.fleet_size is None or rules.fleet_size > 1:
            out.append(Log("isolated: holding", {"silent_s": round(silent, 1)}))
            return _start(state, Op.HOLD, s.mono, out, hold=Hold.ISOLATED)
    elif state.phase is Phase.HOLDING and state.hold is Hold.ISOLATED:
        if silent < 1.0:
            out.append(Log("heard the network again: resuming"))
            return _start(state, Op.RESUME, s.mono, out)
        held_at = state.held_isolated_at if state.held_isolated_at is not None else s.now
        if s.now - held_at > cfg.rtl_timeout_s:
            out.append(Log("still isolated: returning to launch"))
            return _start(state, Op.RTL, s.mono, out)
    return state


def _check_unfinished_rejoin(state: AgentState, mono: float, out: list[Do]) -> AgentState:
    """A hold on the way into velocity control (a takeoff whose GUIDED/OFFBOARD entry
    failed, a rejoin after a link loss or an autopilot failsafe) is retried, paced by
    ``retry_at``: the drone hovers meanwhile. A commanded or isolated hold is not."""
    if state.phase is Phase.HOLDING and state.hold in REJOIN_HOLDS:
        out.append(Log("entering velocity control again", {"reason": state.hold},
                       once_per="rejoin"))  # fmt: skip
        return _start(state, Op.RESUME, mono, out)
    return state


def _while_link_lost(state: AgentState, s: Sense, rules: Rules, out: list[Do]) -> AgentState:
    """Heard again for a second (fresh telemetry): rejoin as the vehicle's mode allows.
    Silent for ``link_release_s``: close the link, so that the setpoint stream stops and
    the autopilot's own failsafe acts even if it still hears us, and reconnect."""
    if not s.link_healthy:
        state = replace(state, back_at=None)
        lost_at = state.lost_at if state.lost_at is not None else s.mono
        if s.mono - lost_at > rules.settings.link_release_s and state.op is not Op.RELEASE:
            out.append(Log("vehicle silent: releasing the link and reconnecting"))
            state = _start(state, Op.RELEASE, s.mono, out)
        return state
    if state.back_at is None:
        return replace(state, back_at=s.mono)
    if s.mono - state.back_at > 1.0 and s.tel is not None and state.running is None:
        out.append(Present(True))
        return _adopt(state, s.latest, Hold.LINK_RESTORED, s.mono, out)
    return state


def _adopt(
    state: AgentState, tel: Telemetry | None, reason: Hold, mono: float, out: list[Do]
) -> AgentState:
    """The vehicle heard again after a silence: rejoin (holding meanwhile), or take it up
    where ``found_phase`` says it is."""
    phase = found_phase(tel, state.custody, state.loss) if tel is not None else Phase.ON_GROUND
    if phase is not None:
        return _take_up(state, tel, phase, mono, out)
    state = _goto(replace(state, hold=reason), Phase.HOLDING, mono, out)
    return _start(state, Op.RESUME, mono, out)


def _take_up(
    state: AgentState, tel: Telemetry | None, phase: Phase, mono: float, out: list[Do]
) -> AgentState:
    """Follow a vehicle found in ``phase``: someone else's, the operator's hold, its RTL,
    landing or the ground."""
    if phase in HANDS_OFF and tel is not None:
        return _hand_off(state, tel, "", mono, out, phase)
    if phase is Phase.HOLDING:
        out.append(Log("found in the hold an operator commanded: holding"))
        return _goto(replace(state, hold=Hold.COMMAND), Phase.HOLDING, mono, out)
    return _goto(state, phase, mono, out)


def _hand_off(
    state: AgentState, tel: Telemetry, notice: str, mono: float, out: list[Do],
    phase: Phase | None = None,
) -> AgentState:
    """Someone else has the drone (``phase``, else by ``theirs``): hands off until an
    operator's command, saying whose it is."""
    phase = phase or theirs(tel)
    if phase is Phase.AUTOPILOT_FAILSAFE:
        why = notice or f"the autopilot's failsafe ({tel.mode.value})"
    else:
        said = f"; autopilot: {notice}" if notice else ""  # what MAVSDK shows of a failsafe
        why = f"{tel.mode.value} chosen by someone else{said}"
    out.append(Log("hands off until an operator's command", {"mode": tel.mode.value, "why": why},
                   level=logging.WARNING))  # fmt: skip
    return _goto(replace(state, why=why), phase, mono, out)


# --- an operation ended ------------------------------------------------------------------
def _op_done(state: AgentState, d: OpDone, rules: Rules, out: list[Do]) -> AgentState:
    running = state.running if state.running is not None and state.running.seq == d.seq else None
    if running is not None:
        state = replace(state, running=None)
    if d.ok:
        # a replaced operation that finished anyway changes nothing: its successor decides
        return state if running is None else _succeeded(state, d, running, out)
    if d.op is Op.TAKEOFF and d.latest is not None and is_airborne(d.latest):
        state = replace(state, took_off=True)  # it left the ground, whatever comes next
    if d.op in (Op.TAKEOFF, Op.RESUME) and state.phase is Phase.TAKING_OFF:
        state = _takeoff_failed(state, d, out)
    elif d.op is Op.RELEASE:
        state = _goto(state, Phase.CONNECTING, d.mono, out)
    if d.cancelled:
        return state
    return _failed(state, d.op, d.reason, d.mono, rules, out)


def _failed(
    state: AgentState, op: Op, reason: str, mono: float, rules: Rules, out: list[Do]
) -> AgentState:
    """A failed operation: logged once, and no failsafe operation for ``reconnect_s``."""
    out.append(Log("operation failed", {"operation": op.value, "error": reason},
                   once_per=f"op {op.value}"))  # fmt: skip
    return replace(state, retry_at=mono + rules.settings.reconnect_s)


def _duplicate(me: int) -> str:
    return f"another node announces id {me}: not taking off"


def _unsafe_takeoff(state: AgentState, rules: Rules, out: list[Do]) -> str | None:
    """The refusal of a take-off while the autopilot's own failsafe (what stops the drone
    if this agent dies) is not as needed; None: take off (``ignore``: with a warning)."""
    if not state.failsafe:
        return None
    if rules.ignore_failsafe:
        out.append(Log("taking off WITHOUT the autopilot's own failsafe "
                       "(link.autopilot_failsafe: ignore)", {"problem": state.failsafe},
                       level=logging.WARNING))  # fmt: skip
        return None
    return f"take-off refused: {state.failsafe}"


def _succeeded(state: AgentState, d: OpDone, running: Running, out: list[Do]) -> AgentState:
    if d.op is Op.CONNECT:
        c = d.connection or Connection()
        custody = c.custody if c.custody is not Custody.NONE else state.custody
        state = replace(state, failsafe=c.failsafe, loss=c.loss, custody=custody)
        out.append(Present(True))
        tel = d.latest
        if tel is not None and is_airborne(tel):  # found flying: once landed, it stays landed
            state = replace(state, took_off=True)
        phase = found_phase(tel, custody, c.loss) if tel is not None else Phase.ON_GROUND
        if phase is None:
            out.append(Log("vehicle already airborne: rejoining", {"custody": custody.value}))
            return _start(state, Op.RESUME, d.mono, out)
        return _take_up(state, tel, phase, d.mono, out)
    if d.op is Op.TAKEOFF:  # up: enter velocity control, unless a pilot took it meanwhile
        state = replace(state, took_off=True)
        taken = _taken_during_takeoff(d.latest)
        if taken is not None:
            out.append(Log("control lost during the take-off: hands off until resume",
                           {"mode": d.latest.mode.value if d.latest else "?"}))  # fmt: skip
            return _goto(state, taken, d.mono, out)
        return _start(state, Op.RESUME, d.mono, out)
    if d.op is Op.RELEASE:
        return _goto(state, Phase.CONNECTING, d.mono, out)
    if d.op is Op.DISARM or state.phase is Phase.ON_GROUND:
        # on the ground (a take-off it replaced never left it): the vehicle stays there
        return state
    if d.op is Op.RESUME:
        out.append(Rejoined(d.now))
        state = replace(state, held_isolated_at=None, heard_at=d.now)
        return _goto(state, Phase.JOINING, d.mono, out)
    if d.op is Op.HOLD:
        isolated = running.hold is Hold.ISOLATED
        state = replace(state, hold=running.hold, held_isolated_at=d.now if isolated else None)
        return _goto(state, Phase.HOLDING, d.mono, out)
    phase = Phase.LANDING if d.op is Op.LAND else Phase.RETURNING
    return _goto(replace(state, held_isolated_at=None), phase, d.mono, out)


def _takeoff_failed(state: AgentState, d: OpDone, out: list[Do]) -> AgentState:
    """The take-off (its climb or its entry into velocity control) failed. Up: hover (a
    HOLD operation, held for ``Hold.TAKEOFF_FAILED``), and the supervisor enters velocity
    control again; a pilot's mode is left alone. Still on the ground: disarm (never left
    armed), and auto_takeoff tries again after ``reconnect_s``. A cancelled take-off (a
    newer command replaced it) starts nothing: that command decides."""
    airborne = d.latest is not None and is_airborne(d.latest)
    state = replace(state, took_off=state.took_off or airborne)
    taken = _taken_during_takeoff(d.latest)
    if taken is not None:
        return _goto(state, taken, d.mono, out)
    if airborne:
        state = _goto(replace(state, hold=Hold.TAKEOFF_FAILED), Phase.HOLDING, d.mono, out)
    else:
        state = _goto(state, Phase.ON_GROUND, d.mono, out)
    if d.cancelled:
        return state
    if airborne:
        return _start(state, Op.HOLD, d.mono, out, hold=Hold.TAKEOFF_FAILED)
    return _start(state, Op.DISARM, d.mono, out)


def _taken_during_takeoff(tel: Telemetry | None) -> Phase | None:
    """The phase a vehicle taken out of the take-off's modes is in (a pilot's mode, an
    RTL or landing the autopilot chose), or None: still the agent's to fly."""
    if tel is None or not is_airborne(tel):
        return None
    if tel.failsafe:  # whatever the mode: the autopilot's, not a take-off's hover to resume
        return Phase.AUTOPILOT_FAILSAFE
    if tel.mode in ENTRY_MODES or tel.mode is FlightMode.UNKNOWN:
        return None
    return AUTOPILOT_FLIES.get(tel.mode, theirs(tel))


# --- commands ----------------------------------------------------------------------------
def _command(state: AgentState, c: CommandIn, rules: Rules, out: list[Do]) -> AgentState:
    me = rules.node_id
    if c.action is Ask.RELOCATE:
        if c.point is None:
            out.append(Answer(False, "no point given"))
        elif not c.is_root:
            out.append(Answer(False, f"not the root of channel {c.channel}"))
        elif not c.inside_fence:
            out.append(Answer(False, f"target {c.point} is outside the geofence"))
        else:
            # a relocation naming a channel is a split's, from that channel: kept apart
            keep_apart = c.target_channel is not None
            out += [Relocate(c.point, keep_apart), Log("relocating", {"target": c.point}),
                    Answer(True, f"relocating channel {c.channel}")]  # fmt: skip
        return state
    if c.action in (Ask.SET_CHANNEL, Ask.MERGE_INTO):
        if c.target_channel is None:
            out.append(Answer(False, "no channel given"))
            return state
        # set_channel is a split's (founding the channel, or joining it); merge_into and a
        # split's rollback make a monitor, even of a channel named after this drone
        split = c.action is Ask.SET_CHANNEL
        role = Role.ROOT if split and c.target_channel == me else Role.MONITOR
        if c.is_root and c.target_channel == c.channel:  # its root stays (Membership)
            out.append(Answer(True, f"already root of channel {c.channel}"))
            return state
        out += [TakeChannel(c.target_channel, role is Role.ROOT, split),
                Log("channel", {"channel": c.target_channel, "root": role is Role.ROOT}),
                Answer(True, f"channel {c.target_channel} as {role.value}")]  # fmt: skip
        return state
    answer = already(state, c.action, c.duplicate_id, me)
    if answer is None and c.action is Ask.TAKEOFF:
        refused = _unsafe_takeoff(state, rules, out)
        answer = (False, refused) if refused is not None else None
    if answer is not None:
        out.append(Answer(*answer))
        return state
    return _start(state, FLIGHT[c.action], c.mono, out, command=True)


def already(state: AgentState, action: Ask, duplicate_id: bool, me: int) -> tuple[bool, str] | None:
    """The answer when the action needs no operation (done already, or impossible now)."""
    phase, airborne = state.phase, state.phase in AIRBORNE
    if phase in (Phase.CONNECTING, Phase.LINK_LOST):
        return False, f"vehicle not available ({phase.value})"
    if state.op is FLIGHT[action]:
        return None  # the same operation again: wait on it
    if action is Ask.TAKEOFF:
        if airborne or phase is Phase.TAKING_OFF:
            return True, f"already airborne ({phase.value})"
        if duplicate_id:
            return False, _duplicate(me)
        return None
    if not airborne and phase is not Phase.TAKING_OFF:
        if action is Ask.LAND:
            return True, "already on the ground"
        return False, f"on the ground: send {Ask.TAKEOFF.value} first"
    done = {
        Ask.HOLD: phase is Phase.HOLDING and state.hold is Hold.COMMAND,
        Ask.RESUME: phase in VF_PHASES,
        Ask.LAND: phase is Phase.LANDING,
        Ask.RTL: phase is Phase.RETURNING,
    }
    if done[action]:
        return True, f"already {phase.value}"
    if action is Ask.RESUME and state.leaving:
        return False, "leaving the network (low battery)"
    return None


def transition_table() -> str:
    """TRANSITIONS as the Markdown table of docs/agent.md (one row per reason, its phases
    joined): ``python -m swarmctl.agent.decide`` prints it; a test keeps the two equal."""
    rows: dict[tuple[Phase, str], list[Phase]] = {}
    for (old, new), why in TRANSITIONS.items():
        rows.setdefault((new, why), []).append(old)
    lines = ["| from | to | when |", "|---|---|---|"]
    for (new, why), olds in rows.items():
        lines.append(f"| {', '.join(p.value for p in olds)} | {new.value} | {why} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(transition_table())
