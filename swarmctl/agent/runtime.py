"""The agent: one drone's VF control loop on a vehicle link, gossiping over a GossipNode.

Four concurrent loops share one state: the *force* loop runs the VF step every dT_m
(``control.force_update``, the simulator's code); the *safety* loop turns the newest VF
velocity into the setpoint at 10 Hz (separation, geofence, altitude layer, S_max) so the
link's watchdog sees a live controller; the *publish* loop sends the drone's NodeState
(and, as root, its RootBeacon); the *supervisor* runs the failsafes of SPEC 6 (vehicle
link loss, pilot takeover, low battery, isolation, root loss) and starts the flight
operations (``operations.py``), one at a time. An error in one tick is logged and counted;
it never stops the loops.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable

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
from swarmctl.agent.membership import Membership
from swarmctl.agent.phases import AIRBORNE, VF_PHASES, LoopStats, Phase
from swarmctl.config import Config
from swarmctl.geo import Enu
from swarmctl.gossip.messages import Ack, Command, ControlTrace, Flag, NodeState, in_network
from swarmctl.gossip.node import GossipNode
from swarmctl.vehicle.link import VehicleLink
from swarmctl.vehicle.types import FlightMode, LandedState, Telemetry

_log = logging.getLogger(__name__)
LOG_EVERY_S = 10.0
# holds the agent entered on its way (back) into velocity control: retried until it is in
REJOIN_HOLDS = frozenset({"takeoff failed", "link restored", "autopilot failsafe"})
ENTRY_MODES = frozenset({FlightMode.HOLD, FlightMode.GUIDED, FlightMode.TAKEOFF})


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
        self.settings, self.params = config.agent, config.vf_params()
        self.box = config.field_box()
        self.phase = Phase.CONNECTING
        self.phase_at = mono()
        self.hold_reason = ""
        self.membership = Membership.start(node_id, config.uav.root_id, clock())
        self.centre: Vec2 | None = None
        self.cohesion = 0.0
        self.leaving = False
        self.stopping = False  # a hold/land/RTL is under way: no VF setpoints meanwhile
        self.hold_on_exit = True  # run_agent holds an airborne drone when the agent ends
        self.took_off = False  # auto_takeoff acts once: a drone that landed stays landed
        self.stats = LoopStats()
        self.last_update: ForceUpdate | None = None
        self.errors = 0
        self._vf_velocity: Vec2 = (0.0, 0.0)
        self._vf_at = -math.inf  # monotonic time of the last force update
        # the period's orbit: (shared-clock time of the update, centre then, its velocity);
        # None when the setpoint is the VF velocity itself (free phase, orbit_gain 0)
        self._orbit: tuple[float, Vec2, Vec2] | None = None
        self._separation: Vec2 = (0.0, 0.0)
        self._setpoint: Vec2 = (0.0, 0.0)
        self.heard_at = clock()  # last time it heard a neighbour or its root
        self.held_isolated_at: float | None = None
        self.leave_at: float | None = None
        self.rtl_tries = 0
        self.retry_at = -math.inf  # monotonic: no failsafe operation before this
        self._lost_at = self._back_at = math.nan
        self.op: asyncio.Task[tuple[bool, str]] | None = None
        self.op_name = ""
        self._beacon_seq = 0
        self._last_log: dict[str, float] = {}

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
        """Every dT_m on the monotonic clock (a stepped wall clock must not stall it)."""
        dt = self.params.dt
        due = self._mono()
        while True:
            await asyncio.sleep(min(dt, max(0.0, due - self._mono())))
            now = self._mono()
            late = now - due
            if late < 0:  # woke early (cannot happen on a monotonic clock, but be safe)
                continue
            self.stats.lateness_s.append(late)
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
        """Fresh states, the channel's beacon, and whether the drone is isolated."""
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
            self.heard_at = now
        return heard

    # --- the force loop ----------------------------------------------------------------
    def force_tick(self) -> None:
        """One VF period: hear the network, step, remember the velocity, explain it."""
        now, m = self._clock(), self.membership
        heard = self.hear(now)
        tel = self.telemetry()
        if tel is None or self.phase not in VF_PHASES:
            self._vf_velocity = (0.0, 0.0)
            return
        pos = (tel.position.east_m, tel.position.north_m)
        centre = self.centre or pos
        if self.phase is Phase.JOINING and (m.is_root or m.root_centre is not None):
            self.set_phase(Phase.MONITORING)
        own = Own(self.node_id, m.channel, m.is_root, pos, centre)
        root = RootView(centre, m.target) if m.is_root else RootView(m.root_centre, m.root_target)
        upd = force_update(
            own, heard, root, now, self.params, self.box, self.config.uav.comm_range_m
        )
        self.centre, self.cohesion, self.last_update = upd.centre, upd.cohesion, upd
        if m.is_root:
            m.reached(upd.centre)
        self._vf_velocity, self._vf_at = upd.velocity, self._mono()
        p = self.params
        if p.phase_locked and p.r_circle > 0 and self.settings.orbit_gain > 0:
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
            )
        )  # fmt: skip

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
    def state(self, tel: Telemetry, now: float, fresh: bool) -> NodeState:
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
        if self.battery_low(tel):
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
        self.gossip.publish_state(self.state(tel, now, fresh))
        m = self.membership
        if m.is_root and not self.leaving and self.phase in (*VF_PHASES, Phase.HOLDING):
            self._beacon_seq += 1
            centre = self.centre or (tel.position.east_m, tel.position.north_m)
            self.gossip.publish_beacon(m.beacon(centre, now, self._beacon_seq))

    async def handle_command(self, cmd: Command) -> Ack:
        return await ops.handle_command(self, cmd)

    # --- the supervisor: failsafes -----------------------------------------------------
    def supervise(self) -> None:
        now, mono = self._clock(), self._mono()
        busy = self.op is not None and not self.op.done()
        if self.phase is Phase.CONNECTING:
            if not busy:
                ops.start(self, ops.connect)
            return
        if self.phase is Phase.ON_GROUND and self.settings.auto_takeoff and not self.took_off:
            if not busy and mono >= self.retry_at:  # a refused takeoff: again after a pause
                ops.start(self, ops.takeoff)
            return
        if self.phase is not Phase.LINK_LOST and not self.link.healthy:
            self._link_lost(mono)
            return
        if self.phase is Phase.LINK_LOST:
            self._while_link_lost(mono)
            return
        tel = self.telemetry()
        if tel is None or busy:
            return
        if self.phase in AIRBORNE and tel.landed is LandedState.ON_GROUND and not tel.armed:
            # before the take-over check: PX4 goes back to OFFBOARD on disarm, which is a
            # landing, not a pilot
            self.set_phase(Phase.ON_GROUND)
            self.leaving = self.leaving and self.battery_low(tel)
            return
        if self._taken_over(tel):
            if ops.chosen_by_failsafe(tel) and self.phase in VF_PHASES:
                # the autopilot's offboard-loss failsafe (this agent stalled), not a pilot
                self.event("autopilot failsafe took the vehicle: taking it back",
                           mode=tel.mode.value)  # fmt: skip
                ops.adopt_vehicle_state(self, reason="autopilot failsafe")
                return
            self.set_phase(Phase.PILOT)  # someone else flies it now: never fight them
            self.event("control lost: hands off until resume", mode=tel.mode.value)
            return
        if mono < self.retry_at:
            return
        heard = self.hear(now)
        self._check_battery(tel, now)
        self._check_isolation(now)
        self._check_unfinished_rejoin()
        self._check_root(now, heard)

    def _taken_over(self, tel: Telemetry) -> bool:
        """The autopilot is in a mode this agent did not put it in (judged on telemetry
        from at least a second after the agent's own last change)."""
        if self.stopping or tel.time_s < self.phase_at + 1.0:
            return False
        if self.phase in VF_PHASES:
            return not self.link.streaming
        if self.phase is Phase.HOLDING and self.hold_reason in REJOIN_HOLDS:
            # on its way into velocity control: where a take-off, a failed entry or the
            # autopilot's failsafe left it (known limit: a pilot's hold looks the same)
            return tel.mode not in ENTRY_MODES and not ops.chosen_by_failsafe(tel)
        expected = {
            Phase.HOLDING: {FlightMode.HOLD},
            Phase.RETURNING: {FlightMode.RTL, FlightMode.LAND},
            Phase.LANDING: {FlightMode.LAND},
        }.get(self.phase)
        return expected is not None and tel.mode not in expected

    def _check_battery(self, tel: Telemetry, now: float) -> None:
        if not self.battery_low(tel) or self.phase not in (*VF_PHASES, Phase.HOLDING):
            return
        if not self.leaving:
            self.leaving, self.leave_at = True, now + self.settings.leave_announce_s
            self.event("battery low: leaving the network", battery=tel.battery_remaining)
        elif self.leave_at is not None and now >= self.leave_at:
            # retried (after retry_at) until it is RETURNING; land where it is if RTL keeps
            # being refused (no home, a geofence): an empty battery must not stay up
            self.rtl_tries += 1
            ops.start(self, ops.rtl if self.rtl_tries <= 3 else ops.land)

    def _check_isolation(self, now: float) -> None:
        s = self.settings
        if self.phase in VF_PHASES and now - self.heard_at > s.isolation_timeout_s:
            if self.config.fleet is None or self.config.fleet.size > 1:
                self.event("isolated: holding", silent_s=round(now - self.heard_at, 1))
                ops.start(self, ops.hold, reason="isolated")
        elif self.phase is Phase.HOLDING and self.hold_reason == "isolated":
            if now - self.heard_at < 1.0:
                self.event("heard the network again: resuming")
                ops.start(self, ops.resume)
            elif now - (self.held_isolated_at or now) > s.rtl_timeout_s:
                self.event("still isolated: returning to launch")
                ops.start(self, ops.rtl)

    def _check_unfinished_rejoin(self) -> None:
        """A hold on the way into velocity control (a takeoff whose OFFBOARD/GUIDED entry
        failed, a rejoin after a link loss or an autopilot failsafe) is retried, paced by
        ``retry_at``: the drone hovers meanwhile. A commanded or isolated hold is not."""
        if self.phase is Phase.HOLDING and self.hold_reason in REJOIN_HOLDS:
            self.event("entering velocity control again", once_per="rejoin",
                       reason=self.hold_reason)  # fmt: skip
            ops.start(self, ops.resume)

    def _check_root(self, now: float, heard: list[NodeState]) -> None:
        m, s = self.membership, self.settings
        if self.phase not in VF_PHASES:
            return
        if not m.root_lost(heard, now, s.root_timeout_s, s.isolation_timeout_s):
            return
        lost = m.root_id
        others = [x for x in heard if x.channel == m.channel and x.id != lost and in_network(x)]
        if not others:  # alone: isolation handles it; electing itself would split the channel
            return
        winner = m.elect(heard, self.cohesion, now)
        self.event("root lost: election", lost=lost, winner=winner, epoch=m.epoch)

    def battery_low(self, tel: Telemetry) -> bool:
        b = tel.battery_remaining
        return math.isfinite(b) and b < self.settings.low_battery

    # --- vehicle link loss -------------------------------------------------------------
    def _link_lost(self, mono: float) -> None:
        if self.op is not None:
            self.op.cancel()
        self.stopping = False
        self.gossip.set_present(False)
        self._lost_at, self._back_at = mono, math.nan
        self.set_phase(Phase.LINK_LOST)

    def _while_link_lost(self, mono: float) -> None:
        """Heard again for a second (fresh telemetry): rejoin as the vehicle's mode allows.
        Silent for ``link_release_s``: close the link, so that the setpoint stream stops
        and the autopilot's own failsafe acts even if it still hears us, and reconnect."""
        if not self.link.healthy:
            self._back_at = math.nan
            if mono - self._lost_at > self.settings.link_release_s:
                self.event("vehicle silent: releasing the link and reconnecting")
                ops.start(self, ops.release)
            return
        if math.isnan(self._back_at):
            self._back_at = mono
        elif mono - self._back_at > 1.0 and self.telemetry() is not None:
            self.gossip.set_present(True)
            ops.adopt_vehicle_state(self)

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

    def set_phase(self, phase: Phase) -> None:
        if phase is not self.phase:
            self.event("phase", old=self.phase.value, new=phase.value)
            self.phase, self.phase_at = phase, self._mono()

    def now(self) -> float:
        return self._clock()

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
