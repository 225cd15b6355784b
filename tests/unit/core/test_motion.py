"""Eqs. (9)-(12), the root rule, the follow-root and no-overshoot extensions, geofence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from swarmctl.core.forces import cohesion_value
from swarmctl.core.motion import clip_to_box, force_step_length, root_step, vf_motion
from swarmctl.core.network import neighbour_csr
from swarmctl.core.params import FieldBox
from swarmctl.core.step import Rows, vf_step

from .test_forces import P

NAN2 = np.full((1, 2), np.nan)
BOX = FieldBox(0.0, 0.0, 1500.0, 1500.0)


def move(
    f_circle, f_local, *, is_root=False, target=NAN2, root_centre=NAN2, stiffness=0.0, params=P
):
    pos = np.array([[100.0, 100.0]])
    centre = np.array([[90.0, 100.0]])
    return vf_motion(
        pos,
        centre,
        np.array([f_circle], float),
        np.array([f_local], float),
        np.array([stiffness]),
        np.array([is_root]),
        root_centre,
        target,
        params,
    )


def test_force_step_length_is_eq10_with_the_optional_cap():
    assert force_step_length(0.0, 7.5, 0.0, False) == 0.0
    assert force_step_length(1.0, 7.5, 0.0, False) == pytest.approx(7.5 * math.exp(-1.0))
    assert force_step_length(1e9, 7.5, 0.0, False) == pytest.approx(7.5)
    assert force_step_length(2.0, 7.5, 1.0, True) == pytest.approx(2.0)  # |F| / stiffness
    assert force_step_length(0.5, 7.5, 0.1, True) == pytest.approx(7.5 * math.exp(-2.0))
    assert force_step_length(float("nan"), 7.5, 1.0, True) == 0.0


def test_monitor_moves_by_eqs_11_and_12():
    plain = P._replace(damped=False, follow_root=False)
    pos, centre = move([15.0, 0.0], [0.0, 2.0], params=plain)
    dist_l = 7.5 * math.exp(-1 / 2.0)
    # drone: u(F_C) * Dist_C (7.5, capped) + u(F_L) * Dist_L; centre: only the local part
    np.testing.assert_allclose(pos[0], [100.0 + 7.5, 100.0 + dist_l])
    np.testing.assert_allclose(centre[0], [90.0, 100.0 + dist_l])


def test_weak_circle_force_gives_proportional_dist_c():
    plain = P._replace(damped=False, follow_root=False)
    pos, _ = move([3.0, 0.0], [0.0, 0.0], params=plain)  # eta_d * 3 * dT = 3 < 7.5
    np.testing.assert_allclose(pos[0], [103.0, 100.0])


def test_root_ignores_local_force_and_holds_without_target():
    pos, centre = move([0.0, 15.0], [5.0, 5.0], is_root=True)
    np.testing.assert_allclose(centre[0], [90.0, 100.0])
    np.testing.assert_allclose(pos[0], [100.0, 107.5])


def test_root_relocates_at_relocate_speed_and_stops_on_target():
    assert root_step(0.0, 0.0, 300.0, 400.0, P) == pytest.approx((1.2, 1.6))  # 2 m/s
    assert root_step(0.0, 0.0, 0.3, 0.4, P) == pytest.approx((0.3, 0.4))  # remaining < step
    assert root_step(0.0, 0.0, np.nan, np.nan, P) == (0.0, 0.0)
    fast = P._replace(relocate_speed=100.0)  # never more than half the speed budget
    assert math.hypot(*root_step(0.0, 0.0, 1000.0, 0.0, fast)) == pytest.approx(7.5)


def test_follow_root_adds_the_roots_step_and_keeps_the_cap():
    root_c = np.array([[0.0, 0.0]])
    target = np.array([[1000.0, 0.0]])
    _, centre = move([0.0, 0.0], [0.0, 0.0], root_centre=root_c, target=target)
    np.testing.assert_allclose(centre[0], [92.0, 100.0])  # 2 m east, like its root
    off = P._replace(follow_root=False)
    _, still = move([0.0, 0.0], [0.0, 0.0], root_centre=root_c, target=target, params=off)
    np.testing.assert_allclose(still[0], [90.0, 100.0])
    _, capped = move([0.0, 0.0], [1e6, 0.0], root_centre=root_c, target=target)
    assert capped[0, 0] - 90.0 == pytest.approx(7.5)


def test_damping_caps_the_step_at_the_linearised_distance_to_equilibrium():
    # |F_L| = 2 with stiffness 1/m: equilibrium 2 m away, eq. (10) alone would go 4.5 m
    _, centre = move([0.0, 0.0], [2.0, 0.0], stiffness=1.0, params=P._replace(follow_root=False))
    np.testing.assert_allclose(centre[0], [92.0, 100.0])


@given(
    arrays(np.float64, (20, 2), elements=st.floats(0, 1500)),
    arrays(np.float64, (20, 2), elements=st.floats(-3000, 4500)),
    st.floats(0, 700),
)
def test_geofence_projection_never_lengthens_a_step_from_inside(start, end, margin):
    inner = FieldBox(margin, margin, 1500 - margin, 1500 - margin)
    start = clip_to_box(start, inner)  # a point inside the (shrunk) fence
    clipped = clip_to_box(end, BOX, margin)
    assert (
        np.linalg.norm(clipped - start, axis=1) <= np.linalg.norm(end - start, axis=1) + 1e-9
    ).all()


def test_geofence_clips_and_never_lengthens_a_step():
    pts = np.array([[-5.0, 10.0], [1600.0, 1600.0], [700.0, 700.0]])
    np.testing.assert_allclose(clip_to_box(pts, BOX), [[0, 10], [1500, 1500], [700, 700]])
    np.testing.assert_allclose(clip_to_box(pts, BOX, margin=40.0)[0], [40.0, 40.0])
    tiny = FieldBox(0.0, 0.0, 50.0, 50.0)  # a margin wider than the box: its middle
    np.testing.assert_allclose(clip_to_box(pts, tiny, margin=40.0), np.full((3, 2), 25.0))


@settings(max_examples=80)
@given(
    st.integers(2, 40),
    st.floats(0, 1000),
    st.tuples(st.booleans(), st.booleans(), st.booleans()),
    st.floats(0.5, 30),
    st.floats(0.2, 5),
    arrays(np.float64, (40, 2), elements=st.floats(0, 1500)),
    arrays(np.float64, (40, 2), elements=st.floats(-60, 60)),
)
def test_no_node_moves_more_than_s_max_dt_per_period(n, t, flags, s_max, dt, base, offset):
    locked, damped, follow = flags
    params = P._replace(
        s_max=s_max,
        s_uav=s_max,
        phase_locked=locked,
        relocate_speed=s_max / 2,
        damped=damped,
        follow_root=follow,
        dt=dt,
    )
    ids = np.arange(n)
    centre = base[:n].copy()
    centre[n // 2] = centre[0]  # include coincident centres
    pos = np.clip(centre + offset[:n], 0, 1500)
    is_root = ids == 0
    root_centre = np.tile(centre[0], (n, 1))
    root_target = np.tile([1400.0, 200.0], (n, 1))
    coh = cohesion_value(centre, root_centre, is_root, params.c_max, params.d_max)
    ptr, idx = neighbour_csr(pos, np.zeros(n, np.int64), np.ones(n, bool), ids, 200.0, n)
    nxt = vf_step(Rows(ids, pos, centre, coh, is_root, root_centre, root_target), ptr, idx, t,
                  params, BOX)  # fmt: skip
    step = np.linalg.norm(nxt.pos - pos, axis=1)
    assert np.isfinite(step).all()
    assert (step <= s_max * params.dt * (1 + 1e-9)).all()
    assert (nxt.pos >= 0).all() and (nxt.pos <= 1500).all()
