"""The agent: one drone's VF control loop on a vehicle link, gossiping over a GossipNode.

Four concurrent loops share one state: the *force* loop runs the VF step every dT_m
(``control.force_update``, the simulator's code); the *safety* loop turns the newest VF
velocity into the setpoint at 10 Hz (separation, geofence, altitude layer, S_max) so the
link's watchdog sees a live controller; the *publish* loop sends the drone's NodeState
(and, as root, its RootBeacon); the *supervisor* runs flight operations one at a time
(take off, hold, resume, land, RTL) and the failsafes of SPEC 6 (vehicle link loss,
pilot takeover, low battery, isolation, root loss).
"""

from __future__ import annotations

import asyncio
import enum
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from swarmctl.agent.control import (
    ForceUpdate,
    Own,
    RootView,
    Vec2,
    climb_rate,
    force_update,
    role_of,
    safe_velocity,
)
from swarmctl.agent.membership import Membership
from swarmctl.config import Config
from swarmctl.gossip.messages import Ack, Action, Command, ControlTrace, Flag, NodeState
from swarmctl.gossip.node import GossipNode
from swarmctl.vehicle.link import VehicleLink
from swarmctl.vehicle.types import LandedState, Telemetry, VehicleError

_log = logging.getLogger(__name__)


class Phase(enum.StrEnum):
    CONNECTING = "connecting"  # no heartbeat or not ready yet
    ON_GROUND = "on_ground"  # ready, waiting for takeoff
    TAKING_OFF = "taking_off"
    JOINING = "joining"  # airborne in velocity control, waiting for its root's beacon
    MONITORING = "monitoring"  # flying the VF scheme
    HOLDING = "holding"  # autopilot hold (command, isolation): see hold_reason
    PILOT = "pilot"  # someone took the vehicle out of GUIDED/OFFBOARD: hands off
    RETURNING = "returning"  # RTL
    LANDING = "landing"
    LINK_LOST = "link_lost"  # the autopilot is silent: not advertised as alive


VF_PHASES = frozenset({Phase.JOINING, Phase.MONITORING})
AIRBORNE = frozenset({*VF_PHASES, Phase.HOLDING, Phase.PILOT, Phase.RETURNING, Phase.LANDING})
FLIGHT_ACTIONS = frozenset({Action.TAKEOFF, Action.HOLD, Action.RESUME, Action.LAND, Action.RTL})


@dataclass
class LoopStats:
    """How well the force loop keeps its schedule (for benchmarks and the debug trace)."""

    updates: int = 0
    overruns: int = 0  # periods skipped because an update came more than dT_m late
    lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=600))


class Agent:
    def __init__(
        self,
        node_id: int,
        link: VehicleLink,
        gossip: GossipNode,
        config: Config,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.node_id, self.link, self.gossip, self.config = node_id, link, gossip, config
        self._clock = clock
        self._settings, self._params = config.agent, config.vf_params()
        self._box = config.field_box()
        self.phase = Phase.CONNECTING
        self.hold_reason = ""
        self.membership = Membership.start(node_id, config.uav.root_id, clock())
        self.centre: Vec2 | None = None
        self.cohesion = 0.0
        self.leaving = False
        self.hold_on_exit = True  # run_agent holds an airborne drone when the agent ends
        self.stats = LoopStats()
        self.last_update: ForceUpdate | None = None
        self._vf_velocity: Vec2 = (0.0, 0.0)
        self._separation: Vec2 = (0.0, 0.0)
        self._setpoint: Vec2 = (0.0, 0.0)
        self._heard_at = clock()  # last time it heard a neighbour or its root
        self._held_isolated_at: float | None = None
        self._leave_at: float | None = None
        self._before_link_loss = Phase.CONNECTING
        self._op: asyncio.Task[tuple[bool, str]] | None = None
        self._op_name = ""
        self._beacon_seq = 0

    # --- lifecycle ---------------------------------------------------------------------
    async def run(self) -> None:
        """Connect, then fly until cancelled; closing the link and session is the caller's."""
        self.gossip.serve_commands(self.handle_command)
        await self._connect()
        async with asyncio.TaskGroup() as tasks:
            tasks.create_task(self._force_loop())
            tasks.create_task(self._safety_loop())
            tasks.create_task(self._publish_loop())
            tasks.create_task(self._supervise_loop())
            if self._settings.auto_takeoff and self.phase is Phase.ON_GROUND:
                self._start_op(Action.TAKEOFF)

    async def _connect(self) -> None:
        s = self._settings
        while True:
            try:
                await self.link.connect(s.connect_timeout_s)
                await self.link.wait_ready(s.ready_timeout_s)
                break
            except VehicleError as err:
                self._event("vehicle not ready", error=str(err))
                await asyncio.sleep(s.reconnect_s)
        tel = self.link.latest
        if tel is not None and tel.landed is LandedState.IN_AIR:  # restarted mid-flight
            self._event("vehicle already airborne: rejoining")
            await self._enter_velocity_control()
        else:
            self._set_phase(Phase.ON_GROUND)

    # --- the force loop ----------------------------------------------------------------
    async def _force_loop(self) -> None:
        dt = self._params.dt
        due = math.ceil(self._clock() / dt) * dt  # on the shared clock's dT_m grid
        while True:
            await asyncio.sleep(max(0.0, due - self._clock()))
            now = self._clock()
            late = now - due
            self.stats.lateness_s.append(late)
            if late > dt:
                self.stats.overruns += int(late // dt)
                due += dt * int(late // dt)
            due += dt
            self.force_tick(now)

    def force_tick(self, now: float) -> None:
        """One VF period: hear the network, step, remember the velocity, explain it."""
        tel = self.link.latest
        heard = self.gossip.neighbours()
        m = self.membership
        entry = self.gossip.beacon_entry(m.channel)
        if entry is not None:
            m.hear_beacon(entry[1], entry[0])
        m.hear_root_state(heard, now)
        # isolation (SPEC 6): a monitor hears neither its root nor a member of its channel;
        # a root hears nobody at all (a one-drone network is not isolated)
        if (heard if m.is_root else any(s.channel == m.channel for s in heard)) or (
            now - m.root_heard_at < 1.0
        ):
            self._heard_at = now
        if tel is None or self.phase not in VF_PHASES:
            self._vf_velocity = (0.0, 0.0)
            return
        pos = (tel.position.east_m, tel.position.north_m)
        centre = self.centre or pos
        if self.phase is Phase.JOINING and (m.is_root or m.root_centre is not None):
            self._set_phase(Phase.MONITORING)
        own = Own(self.node_id, m.channel, m.is_root, pos, centre)
        root = RootView(centre, m.target) if m.is_root else RootView(m.root_centre, m.root_target)
        upd = force_update(
            own, heard, root, now, self._params, self._box, self.config.uav.comm_range_m
        )
        self.centre, self.cohesion, self.last_update = upd.centre, upd.cohesion, upd
        if m.is_root:
            m.reached(upd.centre)
        self._vf_velocity = upd.velocity
        self.stats.updates += 1
        self.safety_tick()
        self.gossip.publish_trace(
            ControlTrace(
                self.node_id,
                now,
                self.phase.value,
                upd.neighbours,
                upd.f_circle,
                upd.f_formation,
                upd.f_cohesion,
                upd.velocity,
                self._separation,
                self._setpoint,
            )
        )

    # --- the safety loop ---------------------------------------------------------------
    async def _safety_loop(self) -> None:
        period = 1.0 / self._settings.safety_rate_hz
        while True:
            await asyncio.sleep(period)
            self.safety_tick()

    def safety_tick(self) -> None:
        """Refresh the setpoint from the newest position: VF velocity + separation, fenced,
        clamped, and the climb toward the altitude layer. Only in velocity control."""
        tel = self.link.latest
        if tel is None or self.phase not in VF_PHASES or not self.link.streaming:
            return
        s = self._settings
        pos = (tel.position.east_m, tel.position.north_m)
        vf = self._vf_velocity if self.phase is Phase.MONITORING else (0.0, 0.0)
        setpoint, self._separation = safe_velocity(
            self.node_id,
            pos,
            vf,
            self.gossip.neighbours(),
            self._box,
            self._params.s_max,
            s.min_separation_m,
            s.separation_gain,
            self._params.dt,
        )
        self._setpoint = setpoint
        up = climb_rate(
            tel.altitude_rel_m,
            s.layer_altitude(self.node_id),
            s.vertical_gain,
            self.config.link.max_climb_m_s,
        )
        self.link.set_velocity_enu(setpoint[0], setpoint[1], up)

    # --- publishing --------------------------------------------------------------------
    async def _publish_loop(self) -> None:
        period = 1.0 / self._settings.state_rate_hz
        while True:
            self.publish()
            await asyncio.sleep(period)

    def state(self, tel: Telemetry, now: float) -> NodeState:
        m, p = self.membership, tel.position
        flags = Flag.NONE
        if self.leaving or self.phase in (Phase.PILOT, Phase.RETURNING, Phase.LANDING):
            flags |= Flag.LEAVING
        if self.phase is Phase.HOLDING:
            flags |= Flag.HOLDING
        if self.phase in (Phase.CONNECTING, Phase.ON_GROUND, Phase.TAKING_OFF):
            flags |= Flag.ON_GROUND
        if self._battery_low(tel):
            flags |= Flag.LOW_BATTERY
        pos = (p.east_m, p.north_m)
        return NodeState(
            id=self.node_id,
            channel=m.channel,
            role=role_of(m.is_root),
            t=now,
            seq=self.gossip.next_seq(),
            pos=pos,
            centre=self.centre or pos,
            vel=(tel.velocity.east_m, tel.velocity.north_m),
            alt_m=p.up_m,
            cohesion=self.cohesion,
            battery=tel.battery_remaining,
            mode=tel.mode.value,
            flags=int(flags),
            phase=self.phase.value,
        )

    def publish(self) -> None:
        tel = self.link.latest
        if tel is None or self.phase in (Phase.LINK_LOST, Phase.CONNECTING):
            return
        now = self._clock()
        self.gossip.publish_state(self.state(tel, now))
        m = self.membership
        if m.is_root and not self.leaving and self.phase in (*VF_PHASES, Phase.HOLDING):
            self._beacon_seq += 1
            centre = self.centre or (tel.position.east_m, tel.position.north_m)
            self.gossip.publish_beacon(m.beacon(centre, now, self._beacon_seq))

    # --- commands ----------------------------------------------------------------------
    async def handle_command(self, cmd: Command) -> Ack:
        """Every command is idempotent: asking for the state the drone is in is 'ok'."""
        me, m, now = self.node_id, self.membership, self._clock()
        if cmd.action is Action.RELOCATE:
            if not m.is_root or cmd.point is None:
                why = f"not the root of channel {m.channel}" if cmd.point else "no point given"
                return Ack(cmd.id, me, False, why)
            if not self._inside_fence(cmd.point):
                return Ack(cmd.id, me, False, f"target {cmd.point} is outside the geofence")
            m.relocate(cmd.point)
            self._event("relocating", target=cmd.point)
            return Ack(cmd.id, me, True, f"relocating channel {m.channel}")
        if cmd.action in (Action.SET_CHANNEL, Action.MERGE_INTO):
            if cmd.channel is None:
                return Ack(cmd.id, me, False, "no channel given")
            m.take_channel(cmd.channel, now)
            self._event("channel", channel=m.channel, root=m.is_root)
            return Ack(cmd.id, me, True, f"channel {m.channel} as {role_of(m.is_root).value}")
        refusal = self._refuse_flight(cmd.action)
        if refusal is not None:
            return Ack(cmd.id, me, refusal[0], refusal[1])
        op = self._start_op(cmd.action)
        await asyncio.wait({op}, timeout=self.config.gossip.command_timeout_s * 0.75)
        if not op.done():
            return Ack(cmd.id, me, True, f"{cmd.action.value} in progress")
        if op.cancelled():
            return Ack(cmd.id, me, False, f"{cmd.action.value} replaced by a newer operation")
        ok, reason = op.result()
        return Ack(cmd.id, me, ok, reason)

    def _refuse_flight(self, action: Action) -> tuple[bool, str] | None:
        """(ok, reason) when the action needs no operation (done already, or impossible)."""
        phase, airborne = self.phase, self.phase in AIRBORNE
        if self._op is not None and not self._op.done() and self._op_name == action.value:
            return None  # the same operation again: wait on it
        if phase in (Phase.CONNECTING, Phase.LINK_LOST):
            return False, f"vehicle not available ({phase.value})"
        if action is Action.TAKEOFF:
            if airborne or phase is Phase.TAKING_OFF:
                return True, f"already airborne ({phase.value})"
            return None
        if not airborne and phase is not Phase.TAKING_OFF:
            return (
                (True, "already on the ground")
                if action is Action.LAND
                else (False, f"on the ground: send {Action.TAKEOFF.value} first")
            )
        done = {
            Action.HOLD: phase is Phase.HOLDING and self.hold_reason == "command",
            Action.RESUME: phase in VF_PHASES,
            Action.LAND: phase is Phase.LANDING,
            Action.RTL: phase is Phase.RETURNING,
        }
        if done[action]:
            return True, f"already {phase.value}"
        if action is Action.RESUME and self.leaving:
            return False, "leaving the network (low battery)"
        return None

    # --- flight operations (one at a time; a new one replaces the running one) ----------
    def _start_op(self, action: Action, reason: str = "command") -> asyncio.Task[tuple[bool, str]]:
        ops: dict[Action, Callable[[], Awaitable[None]]] = {
            Action.TAKEOFF: self._takeoff,
            Action.HOLD: lambda: self._hold(reason),
            Action.RESUME: self._enter_velocity_control,
            Action.LAND: self._land,
            Action.RTL: self._rtl,
        }
        if self._op is not None and not self._op.done():
            if self._op_name == action.value:
                return self._op
            self._op.cancel()
        self._op_name = action.value
        self._op = asyncio.get_running_loop().create_task(self._run_op(action, ops[action]))
        return self._op

    async def _run_op(self, action: Action, op: Callable[[], Awaitable[None]]) -> tuple[bool, str]:
        try:
            await op()
        except VehicleError as err:
            self._event("operation failed", operation=action.value, error=str(err))
            return False, f"{action.value}: {err}"
        return True, f"{action.value}: {self.phase.value}"

    async def _takeoff(self) -> None:
        self._set_phase(Phase.TAKING_OFF)
        try:
            await self.link.arm()
            await self.link.takeoff(self._settings.layer_altitude(self.node_id))
        except VehicleError:
            tel = self.link.latest
            airborne = tel is not None and tel.landed is LandedState.IN_AIR
            self._set_phase(Phase.HOLDING if airborne else Phase.ON_GROUND)
            raise
        await self._enter_velocity_control()

    async def _enter_velocity_control(self) -> None:
        await self.link.set_guided()
        tel = self.link.latest
        if self.centre is None and tel is not None:
            self.centre = (tel.position.east_m, tel.position.north_m)
        self.hold_reason = ""
        self._held_isolated_at = None
        self._heard_at = self._clock()
        # the root-loss grace runs from here: not while it waited on the ground or held
        self.membership.joined_at = max(self.membership.joined_at, self._heard_at)
        self._set_phase(Phase.JOINING)

    async def _hold(self, reason: str) -> None:
        await self.link.hold()
        self.hold_reason = reason
        self._held_isolated_at = self._clock() if reason == "isolated" else None
        self._set_phase(Phase.HOLDING)

    async def _land(self) -> None:
        await self.link.land()
        self._set_phase(Phase.LANDING)

    async def _rtl(self) -> None:
        await self.link.rtl()
        self._set_phase(Phase.RETURNING)

    # --- the supervisor: failsafes -----------------------------------------------------
    async def _supervise_loop(self) -> None:
        while True:
            await asyncio.sleep(0.2)
            self.supervise(self._clock())

    def supervise(self, now: float) -> None:
        s, tel = self._settings, self.link.latest
        busy = self._op is not None and not self._op.done()
        if self.phase is not Phase.LINK_LOST and not self.link.healthy:
            self._link_lost()
            return
        if self.phase is Phase.LINK_LOST:
            if self.link.healthy:
                self._link_back(tel)
            return
        if tel is None or busy:
            return
        if self.phase in VF_PHASES and not self.link.streaming:
            self._set_phase(Phase.PILOT)  # mode changed under us: never fight the pilot
            self._event("control lost: hands off until resume", mode=tel.mode.value)
            return
        if self.phase in (Phase.LANDING, Phase.RETURNING) and tel.landed is LandedState.ON_GROUND:
            self._set_phase(Phase.ON_GROUND)
            return
        self._check_battery(tel, now)
        self._check_isolation(now)
        m = self.membership
        if self.phase not in VF_PHASES:
            return
        # hear the beacon at this rate too: if only the force loop did (once per dT_m), a
        # root_timeout_s <= dT_m would lose a live root between two of its periods
        entry = self.gossip.beacon_entry(m.channel)
        if entry is not None:
            m.hear_beacon(entry[1], entry[0])
        if m.root_lost(self.gossip.neighbours(), now, s.root_timeout_s, s.isolation_timeout_s):
            lost = m.root_id
            winner = m.elect(self.gossip.neighbours(), self.cohesion, now)
            self._event("root lost: election", lost=lost, winner=winner, epoch=m.epoch)

    def _check_battery(self, tel: Telemetry, now: float) -> None:
        if not self._battery_low(tel) or self.phase not in (*VF_PHASES, Phase.HOLDING):
            return
        if not self.leaving:
            self.leaving, self._leave_at = True, now + self._settings.leave_announce_s
            self._event("battery low: leaving the network", battery=tel.battery_remaining)
        elif self._leave_at is not None and now >= self._leave_at:
            self._leave_at = None
            self._start_op(Action.RTL)

    def _check_isolation(self, now: float) -> None:
        s = self._settings
        if self.phase in VF_PHASES and now - self._heard_at > s.isolation_timeout_s:
            if self.config.fleet is None or self.config.fleet.size > 1:
                self._event("isolated: holding", silent_s=round(now - self._heard_at, 1))
                self._start_op(Action.HOLD, reason="isolated")
        elif self.phase is Phase.HOLDING and self.hold_reason == "isolated":
            if now - self._heard_at < 1.0:
                self._event("heard the network again: resuming")
                self._start_op(Action.RESUME)
            elif now - (self._held_isolated_at or now) > s.rtl_timeout_s:
                self._event("still isolated: returning to launch")
                self._start_op(Action.RTL)

    def _battery_low(self, tel: Telemetry) -> bool:
        b = tel.battery_remaining
        return math.isfinite(b) and b < self._settings.low_battery

    def _link_lost(self) -> None:
        self._before_link_loss = self.phase
        if self._op is not None:
            self._op.cancel()
        self.gossip.set_present(False)
        self._set_phase(Phase.LINK_LOST)

    def _link_back(self, tel: Telemetry | None) -> None:
        self.gossip.set_present(True)
        if tel is not None and tel.landed is LandedState.IN_AIR:
            if self._before_link_loss in (*VF_PHASES, Phase.HOLDING, Phase.LINK_LOST):
                self._set_phase(Phase.HOLDING)
                self.hold_reason = "link restored"
                self._start_op(Action.RESUME)
            else:
                self._set_phase(self._before_link_loss)
        else:
            self._set_phase(Phase.ON_GROUND)

    # --- helpers -----------------------------------------------------------------------
    def _inside_fence(self, point: Vec2) -> bool:
        b, margin = self._box, self._params.r_circle
        return (
            b.x_min + margin <= point[0] <= b.x_max - margin
            and b.y_min + margin <= point[1] <= b.y_max - margin
        )

    def _set_phase(self, phase: Phase) -> None:
        if phase is not self.phase:
            self._event("phase", old=self.phase.value, new=phase.value)
            self.phase = phase

    def _event(self, what: str, **fields: object) -> None:
        _log.info(
            "node %d: %s%s",
            self.node_id,
            what,
            "".join(f" {k}={v}" for k, v in fields.items()),
            extra={"node": self.node_id, "event": what, "fields": fields},
        )
