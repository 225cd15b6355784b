"""Eqs. (3)-(7) on hand-computed cases, plus properties that must hold for any input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.core.forces import (
    circle_force,
    circle_step_length,
    cohesion_pair,
    cohesion_value,
    coincident_direction,
    formation_pair,
    local_forces,
)
from swarmctl.core.network import neighbour_csr
from swarmctl.core.params import VFParams

P = VFParams(
    r_circle=40.0,
    rho=190.0,
    r_comm=200.0,
    eta_a=0.1,
    eta_r=0.5,
    eta_s=3.0,
    eta_c=1.0,
    eta_d=1.0,
    c_max=40.0,
    d_max=4000.0,
    s_max=15.0,
    s_uav=15.0,
    dt=1.0,
    relocate_speed=2.0,
    phase_locked=True,
    damped=True,
    follow_root=True,
)
NO_ROOT = np.full((1, 2), np.nan)


def one_row(x: float, y: float) -> np.ndarray:
    return np.array([[x, y]])


def test_circle_step_length_is_eq9_capped_at_half_the_budget():
    # eta_d * eta_c * S_uav * dT = 15 > S_max * dT / 2 = 7.5
    assert circle_step_length(P) == 7.5
    slow = P._replace(eta_c=0.2)  # 0.2 * 15 = 3 < 7.5
    assert circle_step_length(slow) == pytest.approx(3.0)


def test_locked_circle_force_points_at_next_phase_point_from_shared_clock():
    # dtheta = 7.5 / 40 = 0.1875 rad per period; at t = 2 s theta = 0.375, q at 0.5625 rad
    centre = one_row(100.0, 200.0)
    pos = one_row(140.0, 200.0)
    f = circle_force(pos, centre, 1, 2.0, P)[0]
    q = np.array([100 + 40 * math.cos(0.5625), 200 + 40 * math.sin(0.5625)])
    expected = 15.0 * (q - pos[0]) / np.linalg.norm(q - pos[0])
    np.testing.assert_allclose(f, expected, rtol=1e-12)
    assert np.linalg.norm(f) == pytest.approx(P.eta_c * P.s_uav)


def test_free_circle_force_uses_the_drones_own_angle():
    centre = one_row(0.0, 0.0)
    pos = one_row(0.0, 40.0)  # angle pi/2, next point at pi/2 + 0.1875
    f = circle_force(pos, centre, 1, 123.0, P._replace(phase_locked=False))[0]
    a = math.pi / 2 + 0.1875
    q = np.array([40 * math.cos(a), 40 * math.sin(a)])
    np.testing.assert_allclose(f, 15.0 * (q - pos[0]) / np.linalg.norm(q - pos[0]), rtol=1e-12)


def test_locked_phase_gives_every_drone_the_same_offset():
    centre = np.array([[0.0, 0.0], [500.0, 300.0], [-200.0, 1000.0]])
    pos = centre + np.array([12.0, -7.0])  # same offset from each centre
    f = circle_force(pos, centre, 3, 7.0, P)
    np.testing.assert_allclose(f, np.repeat(f[:1], 3, axis=0), atol=1e-12)


def test_formation_repels_inside_rho_attracts_beyond_and_is_zero_at_rho():
    # D = 100 < rho: eta_r * (190 - 100) = 45 away from j
    fx, fy, gain = formation_pair(0.0, 0.0, 100.0, 0.0, 1, 2, 190.0, 0.1, 0.5)
    assert (fx, fy, gain) == (pytest.approx(-45.0), pytest.approx(0.0), 0.5)
    # D = 200 > rho: eta_a * (190 - 200) = -1 along u(c_i - c_j) = toward j with magnitude 1
    fx, fy, gain = formation_pair(0.0, 0.0, 0.0, 200.0, 1, 2, 190.0, 0.1, 0.5)
    assert (fx, fy, gain) == (pytest.approx(0.0), pytest.approx(1.0), 0.1)
    assert formation_pair(0.0, 0.0, 190.0, 0.0, 1, 2, 190.0, 0.1, 0.5) == (0.0, 0.0, 0.0)


def test_coincident_centres_push_apart_deterministically_and_antisymmetrically():
    fi = formation_pair(5.0, 5.0, 5.0, 5.0, 3, 8, 190.0, 0.1, 0.5)
    fj = formation_pair(5.0, 5.0, 5.0, 5.0, 8, 3, 190.0, 0.1, 0.5)
    assert math.hypot(fi[0], fi[1]) == pytest.approx(0.5 * 190.0)
    assert fi[0] == -fj[0] and fi[1] == -fj[1]
    assert formation_pair(5.0, 5.0, 5.0, 5.0, 3, 8, 190.0, 0.1, 0.5) == fi  # reproducible
    assert coincident_direction(3, 8) != coincident_direction(3, 9)  # pairs spread out


def test_cohesion_value_is_eq6():
    centre = np.array([[0.0, 0.0], [1000.0, 0.0], [5000.0, 0.0], [1.0, 1.0]])
    root_centre = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [np.nan, np.nan]])
    is_root = np.array([True, False, False, False])
    c = cohesion_value(centre, root_centre, is_root, 40.0, 4000.0)
    # root: C_max; 1000 m: 40 * 3000 / 4000 = 30; beyond D_max: 0; no root known: 0
    np.testing.assert_allclose(c, [40.0, 30.0, 0.0, 0.0])


def test_cohesion_pair_is_eq5_toward_the_higher_neighbour():
    hx, hy = cohesion_pair(0.0, 0.0, 0.0, 190.0, 30.0, 31.0, 3.0)  # dC = 1
    assert (hx, hy) == (pytest.approx(0.0), pytest.approx(3.0 * math.exp(-1.0)))
    assert cohesion_pair(0.0, 0.0, 0.0, 190.0, 31.0, 30.0, 3.0) == (0.0, 0.0)
    assert cohesion_pair(0.0, 0.0, 0.0, 190.0, 30.0, 30.0, 3.0) == (0.0, 0.0)


def monitoring(centre):
    """Every row at the monitoring bound eta_s (NaN: no gathering)."""
    return np.full(centre.shape[0], np.nan)


def three_nodes():
    """Root 0 at the origin, monitor 1 at 100 m east, monitor 2 at 250 m east."""
    ids = np.array([0, 1, 2])
    centre = np.array([[0.0, 0.0], [100.0, 0.0], [250.0, 0.0]])
    is_root = np.array([True, False, False])
    root_centre = np.zeros((3, 2))
    coh = cohesion_value(centre, root_centre, is_root, P.c_max, P.d_max)
    ptr, idx = neighbour_csr(centre, np.zeros(3, np.int64), np.ones(3, bool), ids, 200.0, 3)
    return ids, centre, is_root, root_centre, coh, ptr, idx


def test_local_force_is_eq7_sum_and_root_feels_nothing():
    ids, centre, is_root, root_centre, coh, ptr, idx = three_nodes()
    f_form, f_coh, stiffness = local_forces(
        centre, coh, root_centre, is_root, ids, ptr, idx, P, monitoring(centre)
    )
    assert not f_form[0].any() and not f_coh[0].any()  # the root
    # node 1 hears 0 (100 m) and 2 (150 m): both repel; the root pulls (dC = 40 - 39)
    expected_form = np.array([0.5 * 90 - 0.5 * 40, 0.0])
    np.testing.assert_allclose(f_form[1], expected_form)
    np.testing.assert_allclose(f_coh[1], [-3.0 * math.exp(-1.0 / (40 - coh[1])), 0.0])
    assert stiffness[1] == pytest.approx(1.0)
    # node 2 hears only node 1 (150 m): repelled east, pulled west by node 1 (higher C)
    np.testing.assert_allclose(f_form[2], [0.5 * 40, 0.0])
    np.testing.assert_allclose(f_coh[2], [-3.0 * math.exp(-1.0 / (coh[1] - coh[2])), 0.0])


def test_orphan_is_pulled_toward_its_root_centre():
    ids = np.array([5])
    centre = one_row(1000.0, 0.0)
    root_centre = one_row(0.0, 0.0)
    is_root = np.array([False])
    coh = cohesion_value(centre, root_centre, is_root, P.c_max, P.d_max)  # 30
    ptr, idx = np.array([0, 0]), np.zeros(0, np.int64)
    _, f_coh, _ = local_forces(
        centre, coh, root_centre, is_root, ids, ptr, idx, P, monitoring(centre)
    )
    np.testing.assert_allclose(f_coh[0], [-3.0 * math.exp(-1.0 / 10.0), 0.0])
    # no root known: no pull at all (the agent's isolation rules take over)
    _, f_none, _ = local_forces(centre, coh, NO_ROOT, is_root, ids, ptr, idx, P, monitoring(centre))
    assert not f_none.any()


def test_a_gathering_row_pulls_with_its_own_bound_and_the_rest_with_eta_s():
    ids, centre, is_root, root_centre, coh, ptr, idx = three_nodes()
    bound = np.array([np.nan, 5.0, np.nan])  # node 1's root gathers; node 2 monitors
    _, f_coh, _ = local_forces(centre, coh, root_centre, is_root, ids, ptr, idx, P, bound)
    np.testing.assert_allclose(f_coh[1], [-5.0 * math.exp(-1.0 / (40 - coh[1])), 0.0])
    np.testing.assert_allclose(f_coh[2], [-3.0 * math.exp(-1.0 / (coh[1] - coh[2])), 0.0])
    orphan = one_row(1000.0, 0.0)
    c = cohesion_value(orphan, one_row(0.0, 0.0), np.array([False]), P.c_max, P.d_max)
    _, pulls, _ = local_forces(
        np.vstack([orphan, orphan + np.array([0.0, 500.0])]), np.repeat(c, 2), np.zeros((2, 2)),
        np.array([False, False]), np.array([5, 6]), np.array([0, 0, 0]),
        np.zeros(0, np.int64), P, np.array([0.3, 6.0]),
    )  # fmt: skip
    # the same orphan pull (its exp reused for the second row), each row at its own bound
    assert np.linalg.norm(pulls[0]) == pytest.approx(0.3 * math.exp(-1.0 / 10.0))
    assert np.linalg.norm(pulls[1]) == pytest.approx(6.0 * math.exp(-1.0 / 10.0))


coords = st.floats(-2000, 2000, allow_nan=False)
points = st.tuples(coords, coords)


@given(points, points, st.integers(0, 1000), st.integers(0, 1000))
def test_formation_pair_forces_are_antisymmetric(a, b, i, j):
    if i == j:
        j = i + 1
    fi = formation_pair(a[0], a[1], b[0], b[1], i, j, 190.0, 0.1, 0.5)
    fj = formation_pair(b[0], b[1], a[0], a[1], j, i, 190.0, 0.1, 0.5)
    assert fi[0] == -fj[0] and fi[1] == -fj[1]


@given(points, points, st.floats(0, 100), st.floats(0, 100), st.floats(0, 10))
def test_one_cohesion_term_never_exceeds_eta_s(a, b, c_i, c_j, eta_s):
    hx, hy = cohesion_pair(a[0], a[1], b[0], b[1], c_i, c_j, eta_s)
    assert math.hypot(hx, hy) <= eta_s * (1 + 1e-12)


@settings(max_examples=50)
@given(st.integers(2, 30), points, st.floats(-50, 50))
def test_coincident_nodes_produce_no_nan(n, where, t):
    ids = np.arange(n)
    centre = np.tile(np.array(where), (n, 1))
    is_root = ids == 0
    root_centre = np.tile(np.array(where), (n, 1))
    coh = cohesion_value(centre, root_centre, is_root, P.c_max, P.d_max)
    ptr, idx = neighbour_csr(centre, np.zeros(n, np.int64), np.ones(n, bool), ids, 200.0, n)
    f_form, f_coh, stiffness = local_forces(
        centre, coh, root_centre, is_root, ids, ptr, idx, P, monitoring(centre)
    )
    f_circle = circle_force(centre, centre, n, t, P)
    for f in (f_form, f_coh, stiffness, f_circle):
        assert np.isfinite(f).all()
    assert (np.linalg.norm(f_form[1:], axis=1) > 0).all()  # they do push apart
