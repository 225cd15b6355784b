"""One drone's control law: the core's VF step, then the safety layers of SPEC 6.

Pure functions of what the drone knows (no I/O, no clock): the agent calls
``force_update`` every dT_m and ``safe_velocity`` at the safety rate in between, with the
newest telemetry. Frames: swarm ENU, metres, m/s.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from swarmctl.core.forces import circle_step_length, coincident_direction
from swarmctl.core.params import FieldBox, VFParams
from swarmctl.core.step import Heard, OwnRole, node_step
from swarmctl.gossip.messages import Flag, NodeState, Role, in_network

Vec2 = tuple[float, float]


class Own(NamedTuple):
    """What a drone knows of itself at a force update."""

    id: int
    channel: int
    is_root: bool
    pos: Vec2  # from its autopilot, swarm frame
    centre: Vec2  # its circle centre (agent state)


class RootView(NamedTuple):
    """Its root as the beacon (or, for the root, its own state) says."""

    centre: Vec2 | None  # None: not heard yet
    target: Vec2 | None  # relocation target, None: holding still
    lattice_age: float = math.inf  # coverage mode: s since the network's lattice began


class ForceUpdate(NamedTuple):
    """The VF step's answer for one drone, and the terms behind it (for the debug trace)."""

    velocity: Vec2  # (p_next - p) / dT_m, at most S_max
    centre: Vec2  # c_next
    cohesion: float  # C(i), eq. (6), as the drone announces it
    f_circle: Vec2
    f_formation: Vec2
    f_cohesion: Vec2
    neighbours: int  # rows of its channel within R_comm that counted


def force_update(
    own: Own,
    heard: Sequence[NodeState],
    root: RootView,
    t: float,
    params: VFParams,
    box: FieldBox,
) -> ForceUpdate:
    """Eqs. (3)-(12) for this drone through ``core.step.node_step`` (the simulator's code).

    ``heard`` is every fresh state the drone has; ``node_step`` keeps those of its
    channel within R_comm. A monitor that has not heard its root yet stays where it is.
    """
    if root.centre is None and not own.is_root:
        zero = (0.0, 0.0)
        return ForceUpdate(velocity=zero, centre=own.centre, cohesion=0.0, f_circle=zero,
                           f_formation=zero, f_cohesion=zero, neighbours=0)  # fmt: skip
    rows = [s for s in heard if s.id != own.id]
    n = len(rows) + 1
    ids = np.empty(n, dtype=np.int64)
    pos, centre = np.empty((n, 2)), np.empty((n, 2))
    channel = np.empty(n, dtype=np.int64)
    cohesion, alive = np.zeros(n), np.ones(n, dtype=np.bool_)
    ids[0], pos[0], centre[0], channel[0] = own.id, own.pos, own.centre, own.channel
    for r, s in enumerate(rows, start=1):
        ids[r], pos[r], centre[r], channel[r] = s.id, s.pos, s.centre, s.channel
        cohesion[r], alive[r] = s.cohesion, in_network(s)
    role = OwnRole(own.is_root, root.centre if root.centre is not None else own.centre,
                   root.target, root.lattice_age, gathering_bound(root, params))  # fmt: skip
    step = node_step(Heard(ids, pos, centre, channel, cohesion, alive), role, t, params, box)
    vx = (step.pos[0] - own.pos[0]) / params.dt
    vy = (step.pos[1] - own.pos[1]) / params.dt
    return ForceUpdate(
        velocity=clamp_speed((vx, vy), params.s_max),
        centre=_vec(step.centre),
        cohesion=step.cohesion,
        f_circle=_vec(step.f_circle),
        f_formation=_vec(step.f_formation),
        f_cohesion=_vec(step.f_cohesion),
        neighbours=step.neighbours,
    )


def gathering_bound(root: RootView, params: VFParams) -> float:
    """The cohesion bound the root's beacon implies: eta_s_gather while it is on its way
    to a target (it gathers its network, as in the simulator), else NaN (eta_s)."""
    away = root.centre is not None and root.target is not None
    return params.eta_s_gather if away and math.dist(root.centre, root.target) > 0.0 else math.nan


def warm_up(params: VFParams, box: FieldBox) -> None:
    """Run the compiled kernels once, before any loop starts: numba compiles on first call
    (seconds without a cache), and on the event loop that would starve the vehicle links."""
    cx, cy = (box.x_min + box.x_max) / 2, (box.y_min + box.y_max) / 2
    other = NodeState(
        id=1, channel=0, role=Role.MONITOR, t=0.0, seq=1, pos=(cx + 1.0, cy),
        centre=(cx + 1.0, cy), vel=(0.0, 0.0), alt_m=0.0, cohesion=1.0, battery=1.0,
        mode="guided",
    )  # fmt: skip
    for is_root in (True, False):
        own = Own(id=0, channel=0, is_root=is_root, pos=(cx, cy), centre=(cx, cy))
        for age in (0.0, math.inf):  # coverage mode: an opening and an open net
            root = RootView((cx, cy), (cx + 5.0, cy), age)
            force_update(own, [other], root, 0.0, params, box)


class Orbit(NamedTuple):
    """A drone's place on its locked-phase circle now, and how that place moves."""

    point: Vec2  # m, swarm frame
    velocity: Vec2  # m/s: the centre's drift plus the orbit's tangential speed
    accel: Vec2  # m/s^2: the centripetal acceleration (feed-forward)


def orbit_reference(
    centre: Vec2, centre_velocity: Vec2, since_s: float, t: float, params: VFParams
) -> Orbit:
    """Where the simulator's node sits at shared-clock time ``t``: on its circle at the
    locked angle omega * t (``circle_force`` aims one step ahead of it), around the centre
    ``centre`` of ``since_s`` seconds ago drifting at ``centre_velocity`` (the period's
    formation and cohesion step). Continuous in t, where the VF velocity is one chord per
    period: a drone tracking it flies the circle, not the polygon, and can be corrected
    for its own lag."""
    omega = circle_step_length(params) / (params.r_circle * params.dt)
    theta = omega * t
    c, s, r = math.cos(theta), math.sin(theta), params.r_circle
    cx = centre[0] + centre_velocity[0] * since_s
    cy = centre[1] + centre_velocity[1] * since_s
    return Orbit(
        point=(cx + r * c, cy + r * s),
        velocity=(centre_velocity[0] - r * omega * s, centre_velocity[1] + r * omega * c),
        accel=(-r * omega * omega * c, -r * omega * omega * s),
    )


def tracking_velocity(pos: Vec2, orbit: Orbit, gain: float) -> Vec2:
    """The orbit's velocity plus ``gain`` (1/s) times the position error: what keeps a
    drone whose velocity loop lags (or runs slow against drag) on its circle."""
    return (
        orbit.velocity[0] + gain * (orbit.point[0] - pos[0]),
        orbit.velocity[1] + gain * (orbit.point[1] - pos[1]),
    )


_ON_GROUND = int(Flag.ON_GROUND)


class Seen(NamedTuple):
    """How neighbours are seen for separation: at ``now`` (the shared clock), each where
    its announced velocity has taken it since its state's time; a state older than
    ``fresh_s`` is not used, and one that may have come within reach since (at ``s_max``)
    leaves the drone blind: it flies no faster than ``blind_speed`` until it is heard."""

    now: float
    fresh_s: float
    s_max: float
    blind_speed: float


def separation(
    own_id: int,
    pos: Vec2,
    heard: Sequence[NodeState],
    min_separation_m: float,
    gain: float,
    seen: Seen | None = None,
) -> tuple[Vec2, bool]:
    """Short-range repulsion between actual positions (SPEC 6), from every drone heard,
    whatever its channel: ``gain`` m/s per metre closer than ``min_separation_m``; and
    whether a neighbour not heard fresh may be within reach (``seen``; None: positions as
    heard, none blind)."""
    vx = vy = 0.0
    x, y = pos
    blind = False
    for s in heard:  # 10 Hz x every drone heard: plain floats and box tests before hypot
        px, py = s.pos
        if seen is not None:
            age = max(0.0, seen.now - s.t)
            px, py = px + s.vel[0] * age, py + s.vel[1] * age
            if age > seen.fresh_s:  # where it may be by now: near enough to be in reach?
                reach = min_separation_m + seen.s_max * age
                if not blind and abs(x - px) < reach and abs(y - py) < reach:
                    blind = s.id != own_id and not s.flags & _ON_GROUND and (
                        math.hypot(x - px, y - py) < reach
                    )
                continue
        dx, dy = x - px, y - py
        if abs(dx) >= min_separation_m or abs(dy) >= min_separation_m:
            continue
        if s.id == own_id or s.flags & _ON_GROUND:
            continue
        d = math.hypot(dx, dy)
        if d >= min_separation_m:
            continue
        if d < 1e-6:
            ux, uy = coincident_direction(own_id, s.id)
        else:
            ux, uy = dx / d, dy / d
        push = gain * (min_separation_m - d)
        vx += push * ux
        vy += push * uy
    return (vx, vy), blind


def separation_velocity(
    own_id: int, pos: Vec2, heard: Sequence[NodeState], min_separation_m: float, gain: float,
    seen: Seen | None = None,
) -> Vec2:  # fmt: skip
    """The repulsion term of ``separation``."""
    return separation(own_id, pos, heard, min_separation_m, gain, seen)[0]


def clamp_speed(v: Vec2, s_max: float) -> Vec2:
    speed = math.hypot(*v)
    if speed <= s_max or speed == 0.0:
        return float(v[0]), float(v[1])
    k = s_max / speed * (1.0 - 4 * sys.float_info.epsilon)  # never a rounding step above
    return v[0] * k, v[1] * k


def fence_velocity(pos: Vec2, v: Vec2, box: FieldBox, horizon_s: float) -> Vec2:
    """``v`` clipped so that ``pos + v * horizon_s`` stays inside the geofence (SPEC 6); a
    drone outside the fence is sent back toward it."""
    x = min(max(pos[0] + v[0] * horizon_s, box.x_min), box.x_max)
    y = min(max(pos[1] + v[1] * horizon_s, box.y_min), box.y_max)
    return (x - pos[0]) / horizon_s, (y - pos[1]) / horizon_s


def safe_velocity(
    own_id: int,
    pos: Vec2,
    vf_velocity: Vec2,
    heard: Sequence[NodeState],
    box: FieldBox,
    s_max: float,
    min_separation_m: float,
    separation_gain: float,
    horizon_s: float,
    seen: Seen | None = None,
) -> tuple[Vec2, Vec2]:
    """The horizontal setpoint: VF velocity plus separation, fenced, at most S_max (at
    most ``seen.blind_speed`` while a neighbour in reach is not heard fresh). Returns
    (setpoint, separation term)."""
    sep, blind = separation(own_id, pos, heard, min_separation_m, separation_gain, seen)
    limit = min(s_max, seen.blind_speed) if blind and seen is not None else s_max
    v = clamp_speed((vf_velocity[0] + sep[0], vf_velocity[1] + sep[1]), limit)
    return clamp_speed(fence_velocity(pos, v, box, horizon_s), limit), sep


def climb_rate(altitude_m: float, target_m: float, gain: float, max_climb_m_s: float) -> float:
    """The vertical term that holds the drone's altitude layer."""
    return max(-max_climb_m_s, min(max_climb_m_s, gain * (target_m - altitude_m)))


def _vec(row: np.ndarray) -> Vec2:
    return float(row[0]), float(row[1])


def role_of(is_root: bool) -> Role:
    return Role.ROOT if is_root else Role.MONITOR
