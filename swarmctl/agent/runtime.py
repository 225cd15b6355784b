"""The agent's shell: one drone's loops on a vehicle link, gossiping over a GossipNode.

Everything the agent *decides* is ``decide.decide`` (a pure function of an immutable
``AgentState`` and one input); this shell only gathers inputs and performs the actions it
returns. Four concurrent loops: the *force* loop runs the VF step every dT_m
(``control.force_update``, the simulator's code); the *safety* loop turns the newest VF
velocity into the setpoint at 10 Hz (separation, geofence, altitude layer, S_max) so the
link's watchdog sees a live controller; the *publish* loop sends the drone's NodeState
(and, as root, its RootBeacon); the *supervisor* senses the vehicle and the network every
0.2 s for ``decide``, and runs the operations it starts (``operations.py``), one at a
time. An error in one tick is logged and counted; it never stops the loops.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable

from swarmctl.agent import decide as core
from swarmctl.agent import operations as ops
from swarmctl.agent.control import (
    ForceUpdate,
    Own,
    RootView,
    Vec2,
    climb_rate,
    force_update,
    orbit_reference,
    role_of,
    safe_velocity,
    tracking_velocity,
)
from swarmctl.agent.decide import AgentState, CommandIn, OpDone, Rules, Running, Sense
from swarmctl.agent.membership import Membership
from swarmctl.agent.phases import VF_PHASES, LoopStats, Phase
from swarmctl.config import Config
from swarmctl.core.lattice import is_opening
from swarmctl.geo import Enu
from swarmctl.gossip.messages import (
    Ack,
    Command,
    ControlTrace,
    Flag,
    NodeState,
    RootBeacon,
    in_network,
)
from swarmctl.gossip.node import GossipNode
from swarmctl.vehicle.link import VehicleLink
from swarmctl.vehicle.types import LandedState, Telemetry, VehicleError

_log = logging.getLogger(__name__)
LOG_EVERY_S = 10.0
STAGGER = 0.6180339887  # golden ratio: consecutive ids spread evenly over the period


class Agent:
    def __init__(
        self,
        node_id: int,
        link: VehicleLink,
        gossip: GossipNode,
        config: Config,
        clock: Callable[[], float] = time.time,
        reopen: Callable[[], VehicleLink] | None = None,
        mono: Callable[[], float] = time.monotonic,
    ) -> None:
        """``clock`` is the fleet's shared clock (circle phase, message times); durations
        run on ``mono``, the clock the link stamps its telemetry with. ``reopen`` makes a
        fresh link after a failed connect or a released one (None: retry the same)."""
        self.node_id, self.link, self.gossip, self.config = node_id, link, gossip, config
        self._clock, self._mono, self._reopen = clock, mono, reopen
        self.settings = config.agent
        self.params = config.flown_params()
        self.box = config.field_box()
        self.rules = Rules(node_id, self.settings, config.fleet.size if config.fleet else None)
        self.state: AgentState = core.initial(clock(), mono())
        self.membership = Membership.start(node_id, config.uav.root_id, clock())
        self.membership.anchored = self.params.square
        self.centre: Vec2 | None = None
        self.cohesion = 0.0
        self.hold_on_exit = True  # run_agent holds an airborne drone when the agent ends
        self.stats = LoopStats()
        self._late_s = 0.0  # lateness of the force update under way (in its trace)
        self.last_update: ForceUpdate | None = None
        self.errors = 0
        self.op: asyncio.Task[tuple[bool, str]] | None = None  # the running operation
        self._op_seq = 0  # its Running.seq
        self._heard: list[NodeState] = []  # what the last supervisor tick heard
        self._vf_velocity: Vec2 = (0.0, 0.0)
        self._vf_at = -math.inf  # monotonic time of the last force update
        # the period's orbit: (shared-clock time of the update, centre then, its velocity);
        # None when the setpoint is the VF velocity itself (free phase, orbit_gain 0)
        self._orbit: tuple[float, Vec2, Vec2] | None = None
        self._separation: Vec2 = (0.0, 0.0)
        self._setpoint: Vec2 = (0.0, 0.0)
        self._beacon_seq = 0
        self._last_log: dict[str, float] = {}

    # --- the decided state, as the loops and the tests read it ---------------------------
    @property
    def phase(self) -> Phase:
        return self.state.phase

    @property
    def hold_reason(self) -> str:
        return self.state.hold.value if self.state.hold is not None else ""

    @property
    def leaving(self) -> bool:
        return self.state.leaving

    @property
    def stopping(self) -> bool:
        return self.state.stopping

    @property
    def took_off(self) -> bool:
        return self.state.took_off

    # --- lifecycle ---------------------------------------------------------------------
    async def run(self) -> None:
        """Fly until cancelled; closing the link and the session is the caller's."""
        self.gossip.serve_commands(self.handle_command)
        try:
            async with asyncio.TaskGroup() as tasks:
                tasks.create_task(self._every(1.0 / self.settings.safety_rate_hz, self.safety_tick))
                tasks.create_task(self._every(1.0 / self.settings.state_rate_hz, self.publish))
                tasks.create_task(self._every(0.2, self.supervise))
                tasks.create_task(self._force_loop())
        finally:
            if self.op is not None:
                self.op.cancel()
                await asyncio.gather(self.op, return_exceptions=True)

    async def _every(self, period_s: float, tick: Callable[[], None]) -> None:
        while True:
            self._guarded(tick)
            await asyncio.sleep(period_s)

    def _guarded(self, tick: Callable[[], None]) -> None:
        try:
            tick()
        except Exception as err:  # a bug or bad data in one tick must not stop the drone's loops
            self.errors += 1
            self.event(f"{tick.__name__} failed", once_per="tick error", error=repr(err))

    async def _force_loop(self) -> None:
        """Every dT_m on the monotonic clock (a stepped wall clock must not stall it), on a
        grid shifted by a fraction of dT_m picked by the node id: agents sharing one
        process (``swarmctl launch``) then update one after another across the period
        instead of all at once, which queued the hundredth ~100 ms behind the first."""
        dt = self.params.dt
        due = self._mono() + dt * ((self.node_id * STAGGER) % 1.0)
        while True:
            await asyncio.sleep(min(dt, max(0.0, due - self._mono())))
            now = self._mono()
            late = now - due
            if late < 0:  # woke early (cannot happen on a monotonic clock, but be safe)
                continue
            self.stats.lateness_s.append(late)
            self._late_s = late
            if late > dt:
                self.stats.overruns += int(late // dt)
                due += dt * int(late // dt)
            due += dt
            self._guarded(self.force_tick)

    # --- what it knows -----------------------------------------------------------------
    def telemetry(self) -> Telemetry | None:
        """The newest snapshot if it is fresh and finite; None means 'position unknown'."""
        tel = self.link.latest
        if tel is None or self._mono() - tel.time_s > self.settings.telemetry_timeout_s:
            return None
        p = tel.position
        if not all(math.isfinite(v) for v in (p.east_m, p.north_m, p.up_m, tel.altitude_rel_m)):
            return None
        return tel

    def hear(self, now: float) -> list[NodeState]:
        """Fresh states, with the channel's beacon and its root's state taken in."""
        heard = self.gossip.neighbours()
        m = self.membership
        entry = self.gossip.beacon_entry(m.channel)
        if entry is not None:
            m.hear_beacon(entry[1], entry[0])
        m.hear_root_state(heard, now)
        return heard

    def sense(self) -> Sense:
        """What the supervisor gathers for ``decide`` every tick."""
        now, m, s = self._clock(), self.membership, self.settings
        heard = self._heard = self.hear(now)
        # isolation (SPEC 6): a monitor hears neither its root nor a member of its channel;
        # a root hears nobody at all (a one-drone network is not isolated)
        network = bool(heard if m.is_root else any(x.channel == m.channel for x in heard))
        lost = m.root_id
        return Sense(
            now=now, mono=self._mono(), tel=self.telemetry(), latest=self.link.latest,
            link_healthy=self.link.healthy, streaming=self.link.streaming,
            heard_network=network or now - m.root_heard_at < 1.0,
            root_known=m.is_root or m.root_centre is not None,
            root_lost=m.root_lost(heard, now, s.root_timeout_s, s.isolation_timeout_s),
            others_in_channel=any(x.channel == m.channel and x.id != lost and in_network(x)
                                  for x in heard),
            duplicate_id=self.gossip.duplicate_id,
        )  # fmt: skip

    # --- the force loop ----------------------------------------------------------------
    def force_tick(self) -> None:
        """One VF period: hear the network, step, remember the velocity, explain it."""
        now, m = self._clock(), self.membership
        heard = self.hear(now)
        tel = self.telemetry()
        if tel is not None and tel.landed is LandedState.ON_GROUND:
            m.forget_lattice()
        if tel is None or self.phase not in VF_PHASES:
            self._vf_velocity = (0.0, 0.0)
            return
        pos = (tel.position.east_m, tel.position.north_m)
        centre = self.centre or pos
        if self.settings.join_on_contact:
            self._join_on_contact(pos, centre, heard, now)
        p = self.params
        own = Own(self.node_id, m.channel, m.is_root, pos, centre)
        if m.is_root and p.square:
            m.begin_lattice(now)
        age = m.lattice_age(now) if p.square else math.inf
        root = (RootView(centre, m.target, age) if m.is_root
                else RootView(m.root_centre, m.root_target, age))  # fmt: skip
        upd = force_update(own, heard, root, now, p, self.box, self.config.uav.comm_range_m)
        self.centre, self.cohesion, self.last_update = upd.centre, upd.cohesion, upd
        if m.is_root and not p.square:  # coverage mode: its block stays anchored there
            m.reached(upd.centre)
        self._vf_velocity, self._vf_at = upd.velocity, self._mono()
        circling = p.r_circle > 0 and not is_opening(p, age)  # an opening net does not circle
        if p.phase_locked and circling and self.settings.orbit_gain > 0:
            drift = ((upd.centre[0] - centre[0]) / p.dt, (upd.centre[1] - centre[1]) / p.dt)
            self._orbit = (now, centre, drift)
        else:
            self._orbit = None
        self.stats.updates += 1
        self.safety_tick()
        self.gossip.publish_trace(
            ControlTrace(
                self.node_id, now, self.phase.value, upd.neighbours, upd.f_circle,
                upd.f_formation, upd.f_cohesion, upd.velocity, self._separation, self._setpoint,
                self._late_s,
            )
        )  # fmt: skip

    def _join_on_contact(self, pos: Vec2, centre: Vec2, heard: list[NodeState], now: float) -> None:
        """My network met an older one here: join it (``Membership.joins_on_contact``)."""
        m = self.membership
        channel = m.joins_on_contact(
            pos, centre, heard, self._beacon_of, self.config.uav.comm_range_m
        )
        if channel is not None:
            self.event("met an older network: joining it", channel=channel, left=m.channel)
            m.take_channel(channel, now)

    def _beacon_of(self, channel: int) -> RootBeacon | None:
        entry = self.gossip.beacon_entry(channel)
        return None if entry is None else entry[1]

    # --- the safety loop ---------------------------------------------------------------
    def safety_tick(self) -> None:
        """Refresh the setpoint from the newest position: VF velocity + separation, fenced,
        clamped, and the climb toward the altitude layer. Only in velocity control; with
        no fresh position, or a VF velocity older than 1.5 periods, the drone stops."""
        if self.phase not in VF_PHASES or self.stopping or not self.link.streaming:
            return
        tel = self.telemetry()
        if tel is None:
            self.link.set_velocity_enu(0.0, 0.0, 0.0)
            return
        s, dt = self.settings, self.params.dt
        mono = self._mono()
        pos = (tel.position.east_m, tel.position.north_m)
        fresh = mono - self._vf_at <= 1.5 * dt
        vf: Vec2 = (0.0, 0.0)
        accel: Enu | None = None
        if self.phase is Phase.MONITORING and fresh:
            vf, accel = self._orbit_setpoint(tel, mono, self._vf_velocity)
        setpoint, self._separation = safe_velocity(
            self.node_id, pos, vf, self.gossip.neighbours(), self.box, self.params.s_max,
            s.min_separation_m, s.separation_gain, dt,
        )  # fmt: skip
        self._setpoint = setpoint
        up = climb_rate(
            tel.altitude_rel_m, s.layer_altitude(self.node_id), s.vertical_gain,
            self.config.link.max_climb_m_s,
        )  # fmt: skip
        self.link.set_velocity_enu(setpoint[0], setpoint[1], up, accel)

    def _orbit_setpoint(self, tel: Telemetry, mono: float, vf: Vec2) -> tuple[Vec2, Enu | None]:
        """The VF velocity as orbit tracking (see ``control.orbit_reference``): the circle
        point of now, its velocity, the position error times ``orbit_gain`` and the
        centripetal feed-forward. The position is brought forward by the telemetry's age."""
        if self._orbit is None:
            return vf, None
        since, centre, drift = self._orbit
        now = self._clock()
        ref = orbit_reference(centre, drift, now - since, now, self.params)
        age = max(0.0, mono - tel.time_s)
        pos = (tel.position.east_m + tel.velocity.east_m * age,
               tel.position.north_m + tel.velocity.north_m * age)  # fmt: skip
        velocity = tracking_velocity(pos, ref, self.settings.orbit_gain)
        if math.dist(pos, ref.point) > self.params.r_circle / 2:
            return velocity, None  # still closing in: the orbit's curvature is not ours yet
        return velocity, Enu(ref.accel[0], ref.accel[1], 0.0)

    # --- publishing --------------------------------------------------------------------
    def node_state(self, tel: Telemetry, now: float, fresh: bool) -> NodeState:
        m, p = self.membership, tel.position
        flags = Flag.NONE
        if self.leaving or self.phase in (Phase.PILOT, Phase.RETURNING, Phase.LANDING):
            flags |= Flag.LEAVING
        if self.phase is Phase.HOLDING:
            flags |= Flag.HOLDING
        if self.phase is Phase.CONNECTING or tel.landed is LandedState.ON_GROUND:
            flags |= Flag.ON_GROUND
        if not fresh:
            flags |= Flag.VEHICLE_LINK_LOST  # heartbeats but no position: do not count on it
        if core.battery_low(tel, self.settings):
            flags |= Flag.LOW_BATTERY
        pos = (p.east_m, p.north_m)
        return NodeState(
            id=self.node_id, channel=m.channel, role=role_of(m.is_root), t=now,
            seq=self.gossip.next_seq(), pos=pos, centre=self.centre or pos,
            vel=(tel.velocity.east_m, tel.velocity.north_m), alt_m=p.up_m,
            cohesion=self.cohesion, battery=tel.battery_remaining, mode=tel.mode.value,
            flags=int(flags), phase=self.phase.value,
        )  # fmt: skip

    def publish(self) -> None:
        tel = self.link.latest
        if tel is None or self.phase in (Phase.LINK_LOST, Phase.CONNECTING):
            return
        now, fresh = self._clock(), self.telemetry() is not None
        self.gossip.publish_state(self.node_state(tel, now, fresh))
        m = self.membership
        if m.is_root and not self.leaving and self.phase in (*VF_PHASES, Phase.HOLDING):
            self._beacon_seq += 1
            centre = self.centre or (tel.position.east_m, tel.position.north_m)
            self.gossip.publish_beacon(m.beacon(centre, now, self._beacon_seq))

    # --- decisions and their actions ---------------------------------------------------
    def supervise(self) -> None:
        self.apply(self.sense())

    def apply(self, event: core.Input) -> list[core.Do]:
        """``decide`` on one input, then perform what it returns (in order)."""
        self.state, actions = core.decide(self.state, event, self.rules)
        for action in actions:
            self._perform(action)
        return actions

    def _perform(self, action: core.Do) -> None:
        m = self.membership
        match action:
            case core.Start(running=running):
                self._start(running)
            case core.Cancel():
                if self.op is not None:
                    self.op.cancel()
            case core.Present(alive=alive):
                self.gossip.set_present(alive)
            case core.Elect():
                lost, now = m.root_id, self._clock()
                winner = m.elect(self._heard, self.cohesion, now)
                self.event("root lost: election", lost=lost, winner=winner, epoch=m.epoch)
            case core.Rejoined(now=now):
                # the root-loss grace runs from here: not while it waited on the ground
                m.joined_at = max(m.joined_at, now)
                tel = self.link.latest
                if self.centre is None and tel is not None:
                    self.centre = (tel.position.east_m, tel.position.north_m)
            case core.Relocate(point=point, keep_apart=keep_apart):
                m.relocate(point, keep_apart)
            case core.TakeChannel(channel=channel, as_root=as_root, split=split):
                m.take_channel(channel, self._clock(), as_root, split)
            case core.Log(what=what, fields=fields, level=level, once_per=once_per):
                self.event(what, once_per=once_per, level=level, **fields)
            # an Answer is read by handle_command, the caller of apply

    def _start(self, running: Running) -> None:
        """Run ``running`` as the one operation task: a different one still running is
        cancelled (unless it is the one that just ended and started this), the same joined."""
        if self.op is not None and not self.op.done():
            if self._op_seq == running.seq:
                return
            if self.op is not asyncio.current_task():
                self.op.cancel()
        self._op_seq = running.seq
        self.op = asyncio.get_running_loop().create_task(self._run(running))

    async def _run(self, running: Running) -> tuple[bool, str]:
        """One operation's script, reported to ``decide`` however it ends."""
        op = running.op
        script = ops.scripts(self)[op]
        try:
            result = await script()
        except asyncio.CancelledError:
            self._done(running, ok=False, cancelled=True)
            raise
        except (VehicleError, ops.Refused) as err:
            reason = str(err)
        except Exception as err:  # a bug: answer and log it, do not lose it in a task
            reason = f"{type(err).__name__}: {err}"
            self.errors += 1
        else:
            self._done(running, ok=True, latest=result if isinstance(result, Telemetry) else None)
            return True, f"{op.value}: {self.phase.value}"
        self._done(running, ok=False, reason=reason)
        return False, f"{op.value}: {reason}"

    def _done(self, running: Running, ok: bool, reason: str = "", cancelled: bool = False,
              latest: Telemetry | None = None) -> None:  # fmt: skip
        self.apply(OpDone(
            running.seq, running.op, self._clock(), self._mono(), ok, reason, cancelled,
            latest if latest is not None else self.link.latest,
        ))  # fmt: skip

    async def handle_command(self, cmd: Command) -> Ack:
        m = self.membership
        point = cmd.point
        asked = CommandIn(
            cmd.action, self._clock(), self._mono(), m.is_root, m.channel, point, cmd.channel,
            point is None or self.inside_fence(point), self.gossip.duplicate_id,
        )  # fmt: skip
        actions = self.apply(asked)
        for action in actions:
            if isinstance(action, core.Answer):
                return Ack(cmd.id, self.node_id, action.ok, action.text)
        op = self.op
        assert op is not None and any(isinstance(a, core.Start) for a in actions)
        await asyncio.wait({op}, timeout=self.config.gossip.command_timeout_s * 0.75)
        if not op.done():
            return Ack(cmd.id, self.node_id, True, f"{cmd.action.value} in progress")
        if op.cancelled():
            replaced = f"{cmd.action.value} replaced by a newer operation"
            return Ack(cmd.id, self.node_id, False, replaced)
        return Ack(cmd.id, self.node_id, *op.result())

    # --- helpers -----------------------------------------------------------------------
    def reopen_link(self) -> None:
        if self._reopen is not None:
            self.link = self._reopen()

    def inside_fence(self, point: Vec2) -> bool:
        b, margin = self.box, self.params.r_circle
        return (
            b.x_min + margin <= point[0] <= b.x_max - margin
            and b.y_min + margin <= point[1] <= b.y_max - margin
        )

    def mono(self) -> float:
        return self._mono()

    def warn(self, what: str, **fields: object) -> None:
        """A structured warning: something the operator must see."""
        self.event(what, level=logging.WARNING, **fields)

    def event(
        self, what: str, once_per: str | None = None, level: int = logging.INFO, **fields: object
    ) -> None:
        """A structured log line; with ``once_per``, at most one per LOG_EVERY_S."""
        if once_per is not None:
            now = self._mono()
            if now - self._last_log.get(once_per, -math.inf) < LOG_EVERY_S:
                return
            self._last_log[once_per] = now
        _log.log(
            level,
            "node %d: %s%s", self.node_id, what,
            "".join(f" {k}={v}" for k, v in fields.items()),
            extra={"node": self.node_id, "event": what, "fields": fields},
        )  # fmt: skip
