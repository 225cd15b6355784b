"""The agent's shell: one drone's loops on a vehicle link, gossiping over a GossipNode.

Everything the agent *decides* is ``decide.decide`` (a pure function of an immutable
``AgentState`` and one input); this shell only gathers inputs and performs the actions it
returns. Four concurrent loops: the *force* loop asks ``decide`` every dT_m (a
``Period``) and flies the VF step it allows (``Controller.step``, the simulator's code);
the *safety* loop turns the newest VF velocity into the setpoint at 10 Hz (separation,
geofence, altitude layer, S_max) so the link's watchdog sees a live controller; the
*publish* loop sends the drone's NodeState (and, as root, its RootBeacon); the
*supervisor* senses the vehicle and the network every 0.2 s for ``decide``; with a
detector, the *reporter* takes its sightings in and sends them until a ground station
acknowledges them (``reporter.Reporter``, docs/detections.md). Operations
run one at a time (``operations.Operations``). The network membership takes in what is
heard as inputs are gathered, and changes otherwise only as ``decide``'s actions are
performed. An error in one tick is logged and counted; it never stops the loops.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable

from swarmctl.agent import decide as core
from swarmctl.agent.control import Own, RootView, Vec2, role_of
from swarmctl.agent.controller import Controller
from swarmctl.agent.custody import CustodyFile
from swarmctl.agent.decide import AgentState, CommandIn, Period, Rules, Sense
from swarmctl.agent.membership import Membership
from swarmctl.agent.operations import Operations
from swarmctl.agent.phases import HANDS_OFF, VF_PHASES, LoopStats, Phase
from swarmctl.agent.reporter import reporter_for
from swarmctl.agent.whose import battery_low
from swarmctl.config import Config
from swarmctl.gossip.messages import Ack, Command, Flag, NodeState, RootBeacon, in_network
from swarmctl.gossip.node import GossipNode
from swarmctl.logs import NodeLog
from swarmctl.vehicle.link import VehicleLink
from swarmctl.vehicle.types import LandedState, Telemetry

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
        port_offset: int = 0,
    ) -> None:
        """``clock`` is the fleet's shared clock (circle phase, message times); durations
        run on ``mono``, the clock the link stamps its telemetry with. ``reopen`` makes a
        fresh link after a failed connect or a released one (None: retry the same).
        ``port_offset``: its detector port past ``agent.detections.listen`` (launch's)."""
        self.node_id, self.link, self.gossip, self.config = node_id, link, gossip, config
        self._clock, self._mono, self._reopen = clock, mono, reopen
        self.settings = config.agent
        params = config.flown_params()
        self.rules = Rules(
            node_id, self.settings, config.fleet.size if config.fleet else None,
            ignore_failsafe=config.link.autopilot_failsafe == "ignore",
        )  # fmt: skip
        self.state: AgentState = core.initial(clock(), mono())
        self.membership = Membership.start(node_id, config.uav.root_id, clock())
        self.membership.anchored = params.square
        self.controller = Controller(
            node_id, params, config.field_box(), self.settings, config.link.max_climb_m_s, mono
        )
        self.operations = Operations(self, self.apply)
        self.log = NodeLog(_log, node_id, mono, LOG_EVERY_S)
        self.custody = CustodyFile(self.settings.state_dir, node_id, clock, mono)
        self.hold_on_exit = True  # run_agent holds an airborne drone when the agent ends
        self.stats = LoopStats()
        self.errors = 0
        self._heard: list[NodeState] = []  # what the last supervisor tick heard
        self._beacon_seq = 0
        self.reporter = reporter_for(
            node_id, config, gossip, clock, mono, lambda: self.link.latest, port_offset
        )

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

    @property
    def centre(self) -> Vec2 | None:
        """Its circle centre (the controller's)."""
        return self.controller.centre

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
                if self.reporter is not None:
                    tasks.create_task(self.reporter.run())
        finally:
            await self.operations.close()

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
        dt = self.controller.params.dt
        due = self._mono() + dt * ((self.node_id * STAGGER) % 1.0)
        while True:
            await asyncio.sleep(min(dt, max(0.0, due - self._mono())))
            late = self._mono() - due
            if late < 0:  # woke early (cannot happen on a monotonic clock, but be safe)
                continue
            self.stats.late(late)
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
        """Fresh states, the channel's beacon and its root's state taken into the
        membership first (what every decision starts from)."""
        heard = self.gossip.neighbours()
        self.membership.hear(self.gossip.beacon_entry(self.membership.channel), heard, now)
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
            duplicate_id=self.gossip.duplicate_id, silence_s=self.link.silence_s,
            notice=self.link.notice,
        )  # fmt: skip

    # --- the force loop ----------------------------------------------------------------
    def force_tick(self) -> None:
        """One VF period: hear the network, let ``decide`` say whether to step (and join
        an older network met here), then fly the step and explain it."""
        now, m, ctl = self._clock(), self.membership, self.controller
        heard = self.hear(now)
        tel = self.telemetry()
        older = None  # asked only where decide would take it: flying the scheme, joining on
        if tel is not None and self.phase in VF_PHASES and self.settings.join_on_contact:
            pos = (tel.position.east_m, tel.position.north_m)
            older = m.joins_on_contact(
                pos, ctl.centre or pos, heard, self._beacon_of, ctl.params.r_comm
            )
        on_ground = tel is not None and tel.landed is LandedState.ON_GROUND
        period = Period(now=now, position_known=tel is not None, on_ground=on_ground,
                        channel=m.channel, older=older)  # fmt: skip
        actions = self.apply(period)
        if tel is not None and any(isinstance(a, core.Step) for a in actions):
            self._step(tel, heard, now)

    def _step(self, tel: Telemetry, heard: list[NodeState], now: float) -> None:
        """``decide``'s Step: the controller's force update from its root's view (a root
        in coverage mode begins its network's lattice; elsewhere it holds once its centre
        reached its target), the setpoint refreshed at once, the terms published."""
        m, ctl = self.membership, self.controller
        square = ctl.params.square
        pos = (tel.position.east_m, tel.position.north_m)
        centre = ctl.centre or pos
        if m.is_root and square:
            m.begin_lattice(now)
        age = m.lattice_age(now) if square else math.inf
        root = (RootView(centre, m.target, age) if m.is_root
                else RootView(m.root_centre, m.root_target, age))  # fmt: skip
        own = Own(id=self.node_id, channel=m.channel, is_root=m.is_root, pos=pos, centre=centre)
        upd = ctl.step(own, heard, root, now)
        if m.is_root and not square:  # on its target it holds (a coverage block stays anchored)
            m.reached(upd.centre)
        self.stats.updates += 1
        self.safety_tick()
        self.gossip.publish_trace(ctl.trace(now, self.phase.value, self.stats.late_s))

    def _beacon_of(self, channel: int) -> RootBeacon | None:
        entry = self.gossip.beacon_entry(channel)
        return None if entry is None else entry[1]

    # --- the safety loop ---------------------------------------------------------------
    def safety_tick(self) -> None:
        """Refresh the setpoint from the newest position (``Controller.command``). Only in
        velocity control; with no fresh position the drone stops."""
        if self.phase not in VF_PHASES or self.stopping or not self.link.streaming:
            return
        tel = self.telemetry()
        if tel is None:
            self.link.set_velocity_enu(0.0, 0.0, 0.0)
            return
        monitoring = self.phase is Phase.MONITORING
        command = self.controller.command(tel, self.gossip.neighbours(), self._clock(), monitoring)
        self.link.set_velocity_enu(*command)

    # --- publishing --------------------------------------------------------------------
    def node_state(self, tel: Telemetry, now: float, fresh: bool) -> NodeState:
        m, p = self.membership, tel.position
        flags = Flag.NONE
        if self.leaving or self.phase in (*HANDS_OFF, Phase.RETURNING, Phase.LANDING):
            flags |= Flag.LEAVING
        if self.phase is Phase.HOLDING:
            flags |= Flag.HOLDING
        if self.phase is Phase.CONNECTING or tel.landed is LandedState.ON_GROUND:
            flags |= Flag.ON_GROUND
        if not fresh:
            flags |= Flag.VEHICLE_LINK_LOST  # heartbeats but no position: do not count on it
        if battery_low(tel, self.settings):
            flags |= Flag.LOW_BATTERY
        pos = (p.east_m, p.north_m)
        return NodeState(
            id=self.node_id, channel=m.channel, role=role_of(m.is_root), t=now,
            seq=self.gossip.next_seq(), pos=pos, centre=self.controller.centre or pos,
            vel=(tel.velocity.east_m, tel.velocity.north_m), alt_m=p.up_m,
            cohesion=self.controller.cohesion, battery=tel.battery_remaining,
            mode=tel.mode.value, flags=int(flags), phase=self.phase.value, why=self.state.why,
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
            centre = self.controller.centre or (tel.position.east_m, tel.position.north_m)
            self.gossip.publish_beacon(m.beacon(centre, now, self._beacon_seq))

    # --- decisions and their actions ---------------------------------------------------
    def supervise(self) -> None:
        if self.reporter is not None:
            self.reporter.observe(self.link.latest)  # where it was, for its sightings
        self.apply(self.sense())

    def apply(self, event: core.Input) -> list[core.Do]:
        """``decide`` on one input, then perform what it returns (in order)."""
        custody = self.state.custody
        self.state, actions = core.decide(self.state, event, self.rules)
        if self.state.custody is not custody:
            self.custody.save(self.state.custody, self.link)
        for action in actions:
            self._perform(action)
        return actions

    def _perform(self, action: core.Do) -> None:
        m = self.membership
        match action:
            case core.Start(running=running):
                self.operations.start(running)
            case core.Cancel():
                self.operations.cancel()
            case core.Present(alive=alive):
                self.gossip.set_present(alive)
            case core.Elect():
                lost, now = m.root_id, self._clock()
                winner = m.elect(self._heard, self.controller.cohesion, now)
                self.event("root lost: election", lost=lost, winner=winner, epoch=m.epoch)
            case core.Rejoined(now=now):
                m.rejoined(now)
                tel = self.link.latest
                if tel is not None:
                    self.controller.place((tel.position.east_m, tel.position.north_m))
            case core.Relocate(point=point, keep_apart=keep_apart):
                m.relocate(point, keep_apart)
            case core.TakeChannel(channel=channel, as_root=as_root, split=split):
                m.take_channel(channel, self._clock(), as_root, split)
            case core.ForgetLattice():
                m.forget_lattice()
            case core.Idle():
                self.controller.idle()
            case core.Log(what=what, fields=fields, level=level, once_per=once_per):
                self.event(what, once_per=once_per, level=level, **fields)
            # a Step is flown by force_tick, an Answer read by handle_command: the callers
            # of apply

    async def handle_command(self, cmd: Command) -> Ack:
        m = self.membership
        point = cmd.point
        asked = CommandIn(
            action=cmd.action, now=self._clock(), mono=self._mono(), is_root=m.is_root,
            channel=m.channel, point=point, target_channel=cmd.channel,
            inside_fence=point is None or self.inside_fence(point),
            duplicate_id=self.gossip.duplicate_id,
        )  # fmt: skip
        actions = self.apply(asked)
        for action in actions:
            if isinstance(action, core.Answer):
                return self._ack(cmd, action.ok, action.text)
        op = self.operations.task
        assert op is not None and any(isinstance(a, core.Start) for a in actions)
        await asyncio.wait({op}, timeout=self.config.gossip.command_timeout_s * 0.75)
        if not op.done():
            return self._ack(cmd, True, f"{cmd.action.value} in progress")
        if op.cancelled():
            return self._ack(cmd, False, f"{cmd.action.value} replaced by a newer operation")
        return self._ack(cmd, *op.result())

    def _ack(self, cmd: Command, ok: bool, reason: str) -> Ack:
        return Ack(command_id=cmd.id, node=self.node_id, ok=ok, reason=reason)

    # --- helpers -----------------------------------------------------------------------
    def reopen_link(self) -> None:
        if self._reopen is not None:
            self.link = self._reopen()

    def inside_fence(self, point: Vec2) -> bool:
        b, margin = self.controller.box, self.controller.params.r_circle
        return (
            b.x_min + margin <= point[0] <= b.x_max - margin
            and b.y_min + margin <= point[1] <= b.y_max - margin
        )

    def now(self) -> float:
        return self._clock()

    def mono(self) -> float:
        return self._mono()

    def warn(self, what: str, **fields: object) -> None:
        """A structured warning: something the operator must see."""
        self.log.event(what, level=logging.WARNING, **fields)

    def event(
        self, what: str, once_per: str | None = None, level: int = logging.INFO, **fields: object
    ) -> None:
        """A structured log line; with ``once_per``, at most one per LOG_EVERY_S."""
        self.log.event(what, once_per, level, **fields)
