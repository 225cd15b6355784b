"""One drone's control law (swarmctl.agent.control): the core's VF step, then safety."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.agent.control import (
    Own,
    RootView,
    Seen,
    clamp_speed,
    climb_rate,
    fence_velocity,
    force_update,
    orbit_reference,
    safe_velocity,
    separation,
    separation_velocity,
    tracking_velocity,
)
from swarmctl.config import load_config
from swarmctl.core.forces import circle_step_length, cohesion_value, coincident_direction
from swarmctl.core.params import FieldBox
from swarmctl.core.step import Heard, OwnRole, node_step
from swarmctl.gossip.messages import NOT_IN_NETWORK, Flag, NodeState, Role, in_network

CONFIG = load_config("configs/live.yaml")
PARAMS = CONFIG.vf_params()
BOX = CONFIG.field_box()
S_MAX = PARAMS.s_max


def state(
    node: int,
    pos: tuple[float, float],
    centre: tuple[float, float] | None = None,
    channel: int = 0,
    cohesion: float = 30.0,
    flags: Flag = Flag.NONE,
) -> NodeState:
    return NodeState(
        id=node,
        channel=channel,
        role=Role.MONITOR,
        t=100.0,
        seq=1,
        pos=pos,
        centre=centre if centre is not None else pos,
        vel=(0.0, 0.0),
        alt_m=20.0,
        cohesion=cohesion,
        battery=0.9,
        mode="guided",
        flags=int(flags),
    )


# a mid-flight neighbourhood of drone 3 at (300, 300): members in range, a member out of
# range, a drone of another channel close by, and members that left the network
HEARD = [
    state(1, (330.0, 310.0), (320.0, 305.0), cohesion=37.0),
    state(2, (270.0, 280.0), (280.0, 285.0), cohesion=35.5),
    state(4, (300.0, 350.0), (305.0, 345.0), cohesion=33.0),
    state(5, (500.0, 500.0), (505.0, 500.0), cohesion=20.0),  # out of R_comm
    state(6, (310.0, 290.0), (312.0, 292.0), channel=9, cohesion=39.0),  # other channel
    state(7, (290.0, 320.0), (291.0, 318.0), cohesion=38.0, flags=Flag.LEAVING),
    state(8, (315.0, 315.0), (318.0, 318.0), cohesion=38.0, flags=Flag.ON_GROUND),
    state(3, (0.0, 0.0), (0.0, 0.0)),  # an echo of my own id: never counts
]
ME = Own(id=3, channel=0, is_root=False, pos=(300.0, 300.0), centre=(302.0, 298.0))


def reference_step(own, heard, root, t, params=PARAMS, cohesion_bound=math.nan):
    """node_step on the same situation, built by hand (row 0 = me, then every other row)."""
    rows = [s for s in heard if s.id != own.id]
    ids = np.array([own.id, *(s.id for s in rows)], dtype=np.int64)
    pos = np.array([own.pos, *(s.pos for s in rows)], dtype=float)
    centre = np.array([own.centre, *(s.centre for s in rows)], dtype=float)
    channel = np.array([own.channel, *(s.channel for s in rows)], dtype=np.int64)
    cohesion = np.array([0.0, *(s.cohesion for s in rows)])
    alive = np.array([True, *(not (s.flags & NOT_IN_NETWORK) for s in rows)])
    root_centre = root.centre if root.centre is not None else own.centre
    role = OwnRole(own.is_root, root_centre, root.target, cohesion_bound=cohesion_bound)
    heard_rows = Heard(ids, pos, centre, channel, cohesion, alive)
    return node_step(heard_rows, role, t, params, BOX)


CORNER = ME._replace(pos=(15.0, 590.0), centre=(20.0, 580.0))  # alone, at the fence


@pytest.mark.parametrize(
    ("own", "root", "t", "counted"),
    [
        (ME, RootView((280.0, 290.0), None), 1234.0, 3),
        (ME, RootView((280.0, 290.0), (400.0, 420.0)), 1235.0, 3),
        (ME._replace(is_root=True), RootView(ME.centre, None), 77.0, 3),
        (ME._replace(is_root=True), RootView(ME.centre, (350.0, 250.0)), 78.0, 3),
        (CORNER, RootView((30.0, 560.0), None), 9.0, 0),
    ],
)
def test_force_update_is_the_cores_node_step(own, root, t, counted):
    upd = force_update(own, HEARD, root, t, PARAMS, BOX)
    ref = reference_step(own, HEARD, root, t)
    assert upd.centre == (ref.centre[0], ref.centre[1])  # bit for bit
    v_ref = ((ref.pos[0] - own.pos[0]) / PARAMS.dt, (ref.pos[1] - own.pos[1]) / PARAMS.dt)
    assert math.hypot(*v_ref) <= S_MAX  # the step already respects S_max: no clamp applied
    assert upd.velocity == v_ref
    assert upd.f_circle == tuple(ref.f_circle)
    assert upd.f_formation == tuple(ref.f_formation)
    assert upd.f_cohesion == tuple(ref.f_cohesion)
    assert upd.neighbours == counted == ref.neighbours  # 1, 2, 4: channel, range, network
    rc = np.array([root.centre])
    expected_c = cohesion_value(
        np.array([own.centre]), rc, np.array([own.is_root]), PARAMS.c_max, PARAMS.d_max
    )[0]
    assert upd.cohesion == expected_c == ref.cohesion
    assert all(math.isfinite(v) for v in (*upd.velocity, *upd.centre, upd.cohesion))


def test_a_member_pulls_with_the_gathering_bound_while_its_root_relocates():
    params = PARAMS._replace(eta_s=0.3, eta_s_gather=5.0)
    centre = (280.0, 290.0)
    holding = force_update(ME, HEARD, RootView(centre, None), 50.0, params, BOX)
    arrived = force_update(ME, HEARD, RootView(centre, centre), 50.0, params, BOX)
    away = RootView(centre, (400.0, 290.0))
    moving = force_update(ME, HEARD, away, 50.0, params, BOX)
    assert arrived == holding  # a reached target gathers nobody
    ratio = math.hypot(*moving.f_cohesion) / math.hypot(*holding.f_cohesion)
    assert ratio == pytest.approx(5.0 / 0.3)  # the same terms, each at the other bound
    gathered = reference_step(ME, HEARD, away, 50.0, params, cohesion_bound=5.0)
    assert moving.f_cohesion == tuple(gathered.f_cohesion)  # the core's node_step, bit for bit


def test_the_neighbour_count_is_the_rows_the_step_used():
    """A second state of an id already heard and a state with a NaN centre are not used
    by node_step; the count reported in the trace says so too (it used to count them)."""
    root = RootView((280.0, 290.0), None)
    clean = force_update(ME, HEARD, root, 1234.0, PARAMS, BOX)
    again = state(1, (301.0, 299.0), (303.0, 297.0), cohesion=39.0)  # id 1 heard twice
    junk = [again, state(40, (305.0, 301.0), (math.nan, 300.0))]
    dirty = force_update(ME, [*HEARD, *junk], root, 1234.0, PARAMS, BOX)
    assert dirty == clean and clean.neighbours == 3


def test_a_monitor_that_has_not_heard_its_root_stays_put():
    upd = force_update(ME, HEARD, RootView(None, None), 50.0, PARAMS, BOX)
    assert upd.velocity == (0.0, 0.0)
    assert upd.centre == ME.centre
    assert upd.neighbours == 0
    # a root never waits for a beacon: it is its own root
    root = ME._replace(is_root=True)
    moving = force_update(root, HEARD, RootView(root.centre, None), 50.0, PARAMS, BOX)
    assert moving.velocity != (0.0, 0.0)


@pytest.mark.parametrize("flag", [Flag.LEAVING, Flag.VEHICLE_LINK_LOST, Flag.ON_GROUND])
def test_neighbours_out_of_the_network_exert_no_force(flag):
    root = RootView((280.0, 290.0), None)
    members = [s for s in HEARD if s.id in (1, 2)]
    # a member right next to my centre: it would push hard if it counted
    close = state(11, (304.0, 300.0), (306.0, 299.0), cohesion=39.5)
    without = force_update(ME, members, root, 500.0, PARAMS, BOX)
    counted = force_update(ME, [*members, close], root, 500.0, PARAMS, BOX)
    assert counted.f_formation != without.f_formation  # the comparison can tell
    flagged = close.__class__(**{**_fields(close), "flags": int(flag)})
    assert not in_network(flagged)
    ignored = force_update(ME, [*members, flagged], root, 500.0, PARAMS, BOX)
    assert ignored == without


def _fields(s: NodeState) -> dict:
    return {f: getattr(s, f) for f in s.__struct_fields__}


def test_low_battery_and_holding_flags_keep_a_neighbour_in_the_network():
    for flag in (Flag.LOW_BATTERY, Flag.HOLDING):
        assert in_network(state(1, (0.0, 0.0), flags=flag))


# --- separation ------------------------------------------------------------------------
MIN_SEP, GAIN = 15.0, 0.5


def test_separation_is_zero_beyond_min_separation():
    heard = [state(1, (315.0, 300.0)), state(2, (300.0, 320.0)), state(4, (250.0, 250.0))]
    assert separation_velocity(3, (300.0, 300.0), heard, MIN_SEP, GAIN) == (0.0, 0.0)


def test_separation_pushes_away_in_proportion_to_the_intrusion():
    v = separation_velocity(3, (300.0, 300.0), [state(1, (306.0, 300.0))], MIN_SEP, GAIN)
    assert v == pytest.approx((-GAIN * (MIN_SEP - 6.0), 0.0))
    # diagonal: along the line between them, gain * (min_sep - d)
    v = separation_velocity(3, (0.0, 0.0), [state(1, (3.0, 4.0))], MIN_SEP, GAIN)
    assert v == pytest.approx((-0.6 * GAIN * 10.0, -0.8 * GAIN * 10.0))
    # two intruders add up; my own echo and grounded drones do not push
    heard = [
        state(1, (306.0, 300.0)),
        state(2, (300.0, 295.0)),
        state(3, (301.0, 300.0)),
        state(5, (299.0, 300.0), flags=Flag.ON_GROUND),
    ]
    v = separation_velocity(3, (300.0, 300.0), heard, MIN_SEP, GAIN)
    assert v == pytest.approx((-GAIN * 9.0, GAIN * 10.0))


def test_separation_counts_drones_of_every_channel():
    other = state(1, (306.0, 300.0), channel=42, flags=Flag.LEAVING)
    v = separation_velocity(3, (300.0, 300.0), [other], MIN_SEP, GAIN)
    assert v == pytest.approx((-GAIN * 9.0, 0.0))


def test_coincident_drones_separate_in_a_deterministic_opposite_direction():
    a = separation_velocity(3, (100.0, 100.0), [state(8, (100.0, 100.0))], MIN_SEP, GAIN)
    b = separation_velocity(8, (100.0, 100.0), [state(3, (100.0, 100.0))], MIN_SEP, GAIN)
    assert math.hypot(*a) == pytest.approx(GAIN * MIN_SEP)
    ux, uy = coincident_direction(3, 8)
    assert a == pytest.approx((GAIN * MIN_SEP * ux, GAIN * MIN_SEP * uy))
    assert b == pytest.approx((-a[0], -a[1]))  # they move apart, not together
    again = separation_velocity(3, (100.0, 100.0), [state(8, (100.0, 100.0))], MIN_SEP, GAIN)
    assert again == a


def moving(node: int, pos, vel, t: float) -> NodeState:
    return msgspec.structs.replace(state(node, pos), vel=vel, t=t)


SEEN = Seen(now=100.6, fresh_s=1.0, s_max=10.0, blind_speed=2.0)


def test_separation_uses_where_a_neighbour_is_by_now():
    heard = [moving(1, (306.0, 300.0), (5.0, 0.0), t=100.0)]  # 0.6 s ago, 3 m further east
    v = separation_velocity(3, (300.0, 300.0), heard, MIN_SEP, GAIN, SEEN)
    assert v == pytest.approx((-GAIN * (MIN_SEP - 9.0), 0.0))
    closing = [moving(1, (306.0, 300.0), (-5.0, 0.0), t=100.0)]  # ... or 3 m closer
    v = separation_velocity(3, (300.0, 300.0), closing, MIN_SEP, GAIN, SEEN)
    assert v == pytest.approx((-GAIN * (MIN_SEP - 3.0), 0.0))
    assert separation_velocity(3, (300.0, 300.0), closing, MIN_SEP, GAIN) == pytest.approx(
        (-GAIN * (MIN_SEP - 6.0), 0.0)
    )  # without ``seen``: as heard


def test_a_neighbour_not_heard_fresh_is_not_used_but_slows_the_drone_while_it_may_be_near():
    old = [moving(1, (306.0, 300.0), (0.0, 0.0), t=99.0)]  # 1.6 s ago
    (v, blind) = separation(3, (300.0, 300.0), old, MIN_SEP, GAIN, SEEN)
    assert v == (0.0, 0.0) and blind
    far = [moving(1, (500.0, 300.0), (0.0, 0.0), t=99.0)]  # 200 m off: 16 m in 1.6 s at S_max
    assert separation(3, (300.0, 300.0), far, MIN_SEP, GAIN, SEEN) == ((0.0, 0.0), False)
    landed = [msgspec.structs.replace(old[0], flags=int(Flag.ON_GROUND))]
    assert not separation(3, (300.0, 300.0), landed, MIN_SEP, GAIN, SEEN)[1]
    fast = (8.0, 0.0)
    slowed, _ = safe_velocity(3, (300.0, 300.0), fast, old, FENCE, S_MAX, MIN_SEP, GAIN, 1.0,
                              SEEN)  # fmt: skip
    assert math.hypot(*slowed) == pytest.approx(SEEN.blind_speed)
    free, _ = safe_velocity(3, (300.0, 300.0), fast, far, FENCE, S_MAX, MIN_SEP, GAIN, 1.0, SEEN)
    assert free == pytest.approx(fast)


# --- speed, fence, altitude ------------------------------------------------------------
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
vectors = st.tuples(finite, finite)
speeds = st.floats(min_value=0.1, max_value=100.0)


@given(vectors, speeds)
def test_clamp_speed_never_exceeds_s_max_and_keeps_the_direction(v, s_max):
    out = clamp_speed(v, s_max)
    speed = math.hypot(*out)
    assert speed <= s_max
    if math.hypot(*v) <= s_max:
        assert out == v
    else:
        assert speed == pytest.approx(s_max)
        assert out[0] * v[1] == pytest.approx(out[1] * v[0], abs=1e-6 * math.hypot(*v))
        assert out[0] * v[0] + out[1] * v[1] > 0


FENCE = FieldBox(0.0, 0.0, 600.0, 600.0)


@given(
    st.tuples(st.floats(0.0, 600.0), st.floats(0.0, 600.0)),
    st.tuples(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0)),
    st.floats(0.1, 5.0),
)
def test_fence_velocity_keeps_the_horizon_point_inside(pos, v, horizon):
    fx, fy = fence_velocity(pos, v, FENCE, horizon)
    x, y = pos[0] + fx * horizon, pos[1] + fy * horizon
    eps = 1e-9
    assert FENCE.x_min - eps <= x <= FENCE.x_max + eps
    assert FENCE.y_min - eps <= y <= FENCE.y_max + eps
    assert abs(fx) <= abs(v[0]) + eps and abs(fy) <= abs(v[1]) + eps  # only ever slowed
    inside = (
        FENCE.x_min <= pos[0] + v[0] * horizon <= FENCE.x_max
        and FENCE.y_min <= pos[1] + v[1] * horizon <= FENCE.y_max
    )
    if inside:
        assert (fx, fy) == pytest.approx(v)


def test_fence_velocity_sends_an_outside_drone_back():
    fx, fy = fence_velocity((-10.0, 300.0), (0.0, 0.0), FENCE, 1.0)
    assert fx == pytest.approx(10.0) and fy == 0.0
    fx, fy = fence_velocity((610.0, 620.0), (3.0, 3.0), FENCE, 2.0)
    assert fx == pytest.approx(-5.0) and fy == pytest.approx(-10.0)
    # the result is still clamped to S_max by safe_velocity
    v, _ = safe_velocity(1, (-500.0, 300.0), (0.0, 0.0), [], FENCE, S_MAX, MIN_SEP, GAIN, 1.0)
    assert v[0] > 0 and math.hypot(*v) <= S_MAX


@given(
    st.tuples(st.floats(-100.0, 700.0), st.floats(-100.0, 700.0)),
    vectors,
    st.lists(st.tuples(st.floats(-100.0, 700.0), st.floats(-100.0, 700.0)), max_size=6),
    speeds,
)
def test_safe_velocity_is_never_faster_than_s_max(pos, vf, others, s_max):
    heard = [state(i + 10, p) for i, p in enumerate(others)]
    heard += [state(99, pos)]  # and one right on top of me
    v, sep = safe_velocity(1, pos, vf, heard, FENCE, s_max, MIN_SEP, GAIN, 1.0)
    assert math.hypot(*v) <= s_max
    assert sep == separation_velocity(1, pos, heard, MIN_SEP, GAIN)
    assert all(math.isfinite(c) for c in (*v, *sep))


def test_safe_velocity_adds_separation_to_the_vf_velocity():
    heard = [state(2, (306.0, 300.0))]
    v, sep = safe_velocity(1, (300.0, 300.0), (1.0, 2.0), heard, FENCE, S_MAX, MIN_SEP, GAIN, 1.0)
    assert sep == pytest.approx((-4.5, 0.0))
    assert v == pytest.approx((1.0 - 4.5, 2.0))


def test_climb_rate_is_proportional_then_clamped():
    assert climb_rate(18.0, 20.0, 0.5, 3.0) == pytest.approx(1.0)
    assert climb_rate(21.0, 20.0, 0.5, 3.0) == pytest.approx(-0.5)
    assert climb_rate(20.0, 20.0, 0.5, 3.0) == 0.0
    assert climb_rate(0.0, 50.0, 0.5, 3.0) == 3.0
    assert climb_rate(80.0, 20.0, 0.5, 3.0) == -3.0


def test_the_orbit_reference_is_the_path_the_simulator_flies():
    """A lone root on its circle, stepped by the VF code itself (force_update ->
    node_step) with the position it reaches each period: at every period it sits on
    orbit_reference's point, within the discretisation (a chord of Dist_C toward the next
    point: under 0.5 m at R_circle 15 m over 400 periods, measured 0.46), so the agent's
    continuous reference is the simulator's trajectory, not a different one."""
    centre = (300.0, 300.0)
    t0 = 1000.0
    pos = orbit_reference(centre, (0.0, 0.0), 0.0, t0, PARAMS).point
    for k in range(1, 400):
        own = Own(0, 0, True, pos, centre)
        upd = force_update(own, [], RootView(centre, None), t0 + k - 1, PARAMS, BOX)
        pos = (pos[0] + upd.velocity[0] * PARAMS.dt, pos[1] + upd.velocity[1] * PARAMS.dt)
        expected = orbit_reference(centre, (0.0, 0.0), 0.0, t0 + k, PARAMS).point
        assert math.dist(pos, expected) < 0.5, k
        assert math.dist(pos, centre) == pytest.approx(PARAMS.r_circle, abs=0.5)


@given(
    t=st.floats(0.0, 1e5),
    drift=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
    since=st.floats(0.0, 1.5),
)
def test_the_orbit_reference_moves_as_its_velocity_and_acceleration_say(t, drift, since):
    centre, h = (100.0, -50.0), 1e-4
    at = orbit_reference(centre, drift, since, t, PARAMS)
    after = orbit_reference(centre, drift, since + h, t + h, PARAMS)
    r = math.dist(at.point, (centre[0] + drift[0] * since, centre[1] + drift[1] * since))
    assert r == pytest.approx(PARAMS.r_circle, rel=1e-9)
    for axis in (0, 1):
        moved = (after.point[axis] - at.point[axis]) / h
        assert moved == pytest.approx(at.velocity[axis], abs=1e-3)
        assert (after.velocity[axis] - at.velocity[axis]) / h == pytest.approx(
            at.accel[axis], abs=1e-3
        )
    speed = math.hypot(at.velocity[0] - drift[0], at.velocity[1] - drift[1])
    assert speed == pytest.approx(circle_step_length(PARAMS) / PARAMS.dt, rel=1e-9)


def test_tracking_corrects_the_position_error_along_the_orbit():
    ref = orbit_reference((0.0, 0.0), (0.0, 0.0), 0.0, 0.0, PARAMS)
    assert tracking_velocity(ref.point, ref, 0.5) == ref.velocity  # on it: its velocity
    behind = (ref.point[0] - 2.0, ref.point[1])
    v = tracking_velocity(behind, ref, 0.5)
    assert v == pytest.approx((ref.velocity[0] + 1.0, ref.velocity[1]))
