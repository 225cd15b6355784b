"""The control loops' state, in one object: what the force loop last computed (centre,
cohesion, VF velocity, the period's orbit) and what the safety loop last sent.

The arithmetic is ``control``'s (pure); this object only remembers between the loops:
the force loop calls ``step`` every dT_m, the safety loop ``command`` at 10 Hz with the
newest position. No I/O; the shared clock's time comes in with each call, and durations
run on the monotonic clock it is given (the one the link stamps telemetry with).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

from swarmctl.agent.control import (
    ForceUpdate,
    Own,
    RootView,
    Seen,
    Vec2,
    clamp_speed,
    climb_rate,
    force_update,
    orbit_reference,
    safe_velocity,
    tracking_velocity,
)
from swarmctl.agent.settings import AgentSettings
from swarmctl.core.lattice import is_opening
from swarmctl.core.params import FieldBox, VFParams
from swarmctl.geo import Enu
from swarmctl.gossip.messages import ControlTrace, NodeState
from swarmctl.vehicle.types import Telemetry

STALE_PERIODS = 1.5  # a VF velocity older than this many periods is not flown


class PeriodOrbit(NamedTuple):
    """The period's orbit: where its centre was at the update (shared clock) and how it
    drifts; the safety loop tracks the circle point around it."""

    since: float
    centre: Vec2
    drift: Vec2  # m/s


class Command(NamedTuple):
    """The setpoint to stream: velocity (m/s, swarm ENU) and the feed-forward, if any."""

    east: float
    north: float
    up: float
    accel: Enu | None = None


class Controller:
    def __init__(
        self,
        node_id: int,
        params: VFParams,
        box: FieldBox,
        settings: AgentSettings,
        max_climb_m_s: float,
        mono: Callable[[], float],
    ) -> None:
        self.node_id, self.params, self.box = node_id, params, box
        self.settings, self.max_climb_m_s, self._mono = settings, max_climb_m_s, mono
        self.centre: Vec2 | None = None  # its circle centre (None until it first flies)
        self.cohesion = 0.0  # C(i), as it announces it
        self.update: ForceUpdate | None = None  # the last force update
        self.velocity: Vec2 = (0.0, 0.0)  # its VF velocity
        self.updated_at = -math.inf  # monotonic time of the last force update
        self.orbit: PeriodOrbit | None = None  # None: the setpoint is the VF velocity itself
        self.separation: Vec2 = (0.0, 0.0)  # the last safety refresh's repulsion term
        self.setpoint: Vec2 = (0.0, 0.0)  # ... and the horizontal velocity it sent

    def place(self, pos: Vec2) -> None:
        """A centre to start from (entering velocity control), unless it has one."""
        if self.centre is None:
            self.centre = pos

    def idle(self) -> None:
        """No VF step this period (not flying it, no position): no VF velocity."""
        self.velocity = (0.0, 0.0)

    def step(self, own: Own, heard: Sequence[NodeState], root: RootView, now: float) -> ForceUpdate:
        """One force update (``control.force_update``, the simulator's step), remembered:
        the new centre and cohesion, the VF velocity, and the period's orbit to track
        (locked phase, circling; an opening net does not circle)."""
        p = self.params
        upd = force_update(own, heard, root, now, p, self.box)
        self.centre, self.cohesion, self.update = upd.centre, upd.cohesion, upd
        self.velocity, self.updated_at = upd.velocity, self._mono()
        circling = p.r_circle > 0 and not is_opening(p, root.lattice_age)
        if p.phase_locked and circling and self.settings.orbit_gain > 0:
            drift = ((upd.centre[0] - own.centre[0]) / p.dt, (upd.centre[1] - own.centre[1]) / p.dt)
            self.orbit = PeriodOrbit(now, own.centre, drift)
        else:
            self.orbit = None
        return upd

    def command(
        self, tel: Telemetry, heard: Sequence[NodeState], now: float, monitoring: bool
    ) -> Command:
        """The setpoint from the newest position: the VF velocity (as orbit tracking,
        while monitoring) plus separation from where the neighbours heard fresh are by
        now, fenced, clamped to S_max (slower while one that may be near is not heard),
        and the climb toward the altitude layer. A VF velocity older than 1.5 periods is
        not flown: stop."""
        s, p, mono = self.settings, self.params, self._mono()
        pos = (tel.position.east_m, tel.position.north_m)
        vf: Vec2 = (0.0, 0.0)
        accel: Enu | None = None
        if monitoring and mono - self.updated_at <= STALE_PERIODS * p.dt:
            vf, accel = self._tracked(tel, now, mono)
        seen = Seen(now, s.separation_fresh_s, p.s_max, s.blind_speed_m_s)
        setpoint, self.separation = safe_velocity(
            self.node_id, pos, vf, heard, self.box, p.s_max, s.min_separation_m,
            s.separation_gain, p.dt, seen,
        )  # fmt: skip
        self.setpoint = setpoint
        up = climb_rate(
            tel.altitude_rel_m, s.layer_altitude(self.node_id), s.vertical_gain, self.max_climb_m_s
        )
        return Command(setpoint[0], setpoint[1], up, accel)

    def _tracked(self, tel: Telemetry, now: float, mono: float) -> tuple[Vec2, Enu | None]:
        """The VF velocity as orbit tracking (see ``control.orbit_reference``): the circle
        point of now, its velocity, the position error times ``orbit_gain`` and the
        centripetal feed-forward. The position is brought forward by the telemetry's age."""
        if self.orbit is None:
            return self.velocity, None
        since, centre, drift = self.orbit
        ref = orbit_reference(centre, drift, now - since, now, self.params)
        age = max(0.0, mono - tel.time_s)
        pos = (tel.position.east_m + tel.velocity.east_m * age,
               tel.position.north_m + tel.velocity.north_m * age)  # fmt: skip
        tracked = tracking_velocity(pos, ref, self.settings.orbit_gain)
        velocity = clamp_speed(tracked, self.params.s_max)  # S_max where it is computed
        if math.dist(pos, ref.point) > self.params.r_circle / 2:
            return velocity, None  # still closing in: the orbit's curvature is not ours yet
        return velocity, Enu(ref.accel[0], ref.accel[1], 0.0)

    def trace(self, now: float, phase: str, late_s: float) -> ControlTrace:
        """Why it moved as it did: the last update's terms and what was sent."""
        upd = self.update
        assert upd is not None, "no force update to explain"
        return ControlTrace(
            node=self.node_id, t=now, phase=phase, neighbours=upd.neighbours,
            f_circle=upd.f_circle, f_formation=upd.f_formation, f_cohesion=upd.f_cohesion,
            v_vf=upd.velocity, v_separation=self.separation, v_setpoint=self.setpoint,
            late_s=late_s,
        )  # fmt: skip
