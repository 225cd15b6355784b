"""Coverage mode's square lattice (core.lattice): who takes which site, how the net opens,
and that a drone's own step is bit-for-bit the simulator's row in coverage mode too."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from swarmctl.core.forces import cohesion_value
from swarmctl.core.lattice import (
    is_opening,
    lattice_forces,
    lattice_spacing,
    root_site_targets,
    sight_range,
)
from swarmctl.core.network import neighbour_csr
from swarmctl.core.step import Heard, OwnRole, node_step
from swarmctl.sim.runner import Simulation

FENCE = (0.0, 0.0, 2000.0, 2000.0)


@pytest.fixture(scope="module")
def params(paper):
    return paper.vf_params(coverage=True)


def site_forces(params, centres, root=0, spacing=None, fence=FENCE):
    """The lattice force on every row of a hand-made network (row ``root`` its root)."""
    centres = np.asarray(centres, dtype=float)
    n = len(centres)
    ids = np.arange(n)
    is_root = ids == root
    ptr, idx = neighbour_csr(
        centres, np.zeros(n, dtype=np.int64), np.ones(n, bool), ids, sight_range(params), n
    )
    root_centre = np.tile(centres[root], (n, 1))
    rho = params.rho if spacing is None else spacing
    force, stiffness = lattice_forces(
        centres, root_centre, is_root, ids, ptr, idx, params, fence, rho, sight_range(params)
    )
    return force / params.eta_a, stiffness  # the force is eta_a times the way to the site


def block(params, root=(1000.0, 1000.0), steps=((0, 0), (1, 0), (0, 1), (-1, 0), (0, -1))):
    return [(root[0] + sx * params.rho, root[1] + sy * params.rho) for sx, sy in steps]


def test_the_coverage_spacing_is_the_link_margin_under_r_comm(paper, params):
    assert params.square and params.rho == pytest.approx(0.995 * paper.uav.comm_range_m)
    assert params.r_circle == paper.coverage.orbit_radius_m
    assert not paper.vf_params().square  # the paper's vf keeps its hex lattice


def test_a_settled_block_stays_where_it_is(params):
    force, stiffness = site_forces(params, block(params))
    assert np.abs(force).max() < 1e-9
    assert stiffness[0] == 0.0 and (stiffness[1:] == params.eta_a).all()  # the root: none


def test_a_drone_off_its_site_is_pulled_back_onto_it(params):
    centres = block(params)
    centres[1] = (centres[1][0] + 12.0, centres[1][1] - 5.0)
    force, _ = site_forces(params, centres)
    assert np.allclose(force[1], [-12.0, 5.0])
    assert np.abs(force[2:]).max() < 1e-9


def test_of_two_drones_on_one_site_the_nearer_stays_the_other_takes_a_free_one(params):
    centres = block(params)
    site = np.array(centres[1])
    centres.append(tuple(site + np.array([3.0, 4.0])))  # row 5 sits 5 m off row 1's site
    force, _ = site_forces(params, centres)
    assert np.allclose(force[1], 0.0)
    goes_to = np.array(centres[5]) + force[5]
    taken = {tuple(np.round(c, 6)) for c in centres[:5]}
    assert tuple(np.round(goes_to, 6)) not in taken  # a free site, not the crowded one
    k = (goes_to - np.array(centres[0])) / params.rho
    assert np.allclose(k, np.round(k)) and np.abs(k - (1, 0)).max() <= 1  # next to it


def test_a_tie_on_one_site_goes_to_the_lower_id(params):
    centres = block(params)
    centres.append(centres[1])  # row 5 exactly on row 1's site
    force, _ = site_forces(params, centres)
    assert np.allclose(force[1], 0.0) and np.linalg.norm(force[5]) > params.rho / 2


def test_a_member_steps_into_a_free_site_nearer_its_root(params):
    steps = ((0, 0), (1, 0), (-1, 0), (0, -1), (0, 2))  # (0, 1) free, row 4 beyond it
    force, _ = site_forces(params, block(params, steps=steps))
    assert np.allclose(force[4], [0.0, -params.rho])  # into (0, 1)
    assert np.allclose(force[1:4], 0.0)


def test_no_member_takes_the_root_site_or_one_outside_the_fence(params):
    steps = ((0, 0), (0, 0), (1, 0))  # row 1 sits on the root's site
    fence = (1000.0 - 1.5 * params.rho, 900.0, 1000.0 + 1.5 * params.rho, 1100.0)
    force, _ = site_forces(params, block(params, steps=steps), fence=fence)
    goes_to = np.array(block(params)[0]) + force[1]
    assert np.allclose(goes_to, block(params, steps=((-1, 0),))[0])  # the only site left


def test_a_drone_with_no_site_of_the_open_net_in_reach_heads_back_inside(params):
    # while the net opens (spacing 70 m) a drone far outside the fence sees no site it
    # may take: it steps toward the fence instead of failing
    centres = [(1000.0, 1000.0), (1000.0 + 12 * params.spread_from, 1000.0)]
    fence = (1000.0 - 2 * params.rho, 1000.0 - 2 * params.rho, 1000.0 + 2 * params.rho,
             1000.0 + 2 * params.rho)  # fmt: skip
    force, _ = site_forces(params, centres, spacing=params.spread_from, fence=fence)
    assert np.isfinite(force).all() and force[1][0] < 0.0


def test_the_net_holds_compact_then_opens_at_its_rate_up_to_rho(params):
    p = params
    assert lattice_spacing(p, 0.0) == lattice_spacing(p, p.spread_hold) == p.spread_from
    assert lattice_spacing(p, p.spread_hold + 10.0) == pytest.approx(
        p.spread_from + 10.0 * p.spread_rate
    )
    assert lattice_spacing(p, 1e6) == p.rho
    assert lattice_spacing(p._replace(spread_rate=0.0), 0.0) == p.rho


def test_an_idle_root_heads_for_the_middle_of_the_field_and_members_follow_once_open(params):
    centre = np.array([[300.0, 400.0], [300.0, 400.0], [300.0, 400.0]])
    is_root = np.array([True, False, False])
    target = np.full((3, 2), np.nan)
    target[2] = (900.0, 100.0)  # row 2's root was sent somewhere: that target stands
    opening = root_site_targets(centre, is_root, target, FENCE, opening=True)
    assert np.allclose(opening[0], (1000.0, 1000.0)) and np.isnan(opening[1:]).all()
    opened = root_site_targets(centre, is_root, target, FENCE, opening=False)
    assert np.allclose(opened[:2], (1000.0, 1000.0)) and np.allclose(opened[2], target[2])


@pytest.mark.parametrize("at_s", [5.0, 30.0, 150.0])  # compact, opening, open
def test_node_step_equals_the_simulator_row_in_coverage_mode(paper, params, at_s):
    sim = Simulation(paper, "vf-coverage", [2])
    sim.run(at_s)
    s = sim.swarm
    if at_s > 100:  # open: a second channel with a travelling root, and a silent drone
        s.split(0, 0, (1200.0, 1200.0), 8, paper.uav.comm_range_m)
        s.alive[17] = False
        sim.run(at_s + 3)
    root_centre, root_target, _ = s.root_view()
    cohesion = cohesion_value(s.centre, root_centre, s.is_root, params.c_max, params.d_max)
    expected = copy.deepcopy(s)
    sim.stepper.step(expected, sim.t)  # what the simulator flies next
    rng = np.random.default_rng(1)
    moved = 0
    for i in np.flatnonzero(s.alive):
        others = rng.permutation(np.flatnonzero(np.arange(len(s.ids)) != i))
        rows = np.concatenate([[i], others])
        heard = Heard(s.ids[rows], s.pos[rows], s.centre[rows], s.channel[rows],
                      cohesion[rows], s.alive[rows])  # fmt: skip
        # the simulator's networks began to form at t = 0: that is the age a root announces
        own = OwnRole(bool(s.is_root[i]), root_centre[i], root_target[i], lattice_age=sim.t)
        mine = node_step(heard, own, sim.t, params, paper.field_box())
        assert np.array_equal(mine.pos, expected.pos[i]), i
        assert np.array_equal(mine.centre, expected.centre[i]), i
        moved += bool(np.linalg.norm(mine.f_formation) > 1e-6)
    assert moved > 0  # sites were still being taken: the comparison exercised the kernel


def test_a_drone_takes_the_age_of_its_network_from_its_root_not_from_the_clock(live_coverage):
    """An agent's clock is the fleet's wall clock: how far its net has opened is the age its
    root announces. Young, the net is compact and nobody circles; old, it is open."""
    params, box = live_coverage.flown_params(), live_coverage.field_box()
    mid = ((box.x_min + box.x_max) / 2, (box.y_min + box.y_max) / 2)
    # row 0: a member 20 m east of its root (row 1), one compact step
    centres = np.array([(mid[0] + 20.0, mid[1]), mid])
    heard = Heard(np.array([1, 0]), centres.copy(), centres, np.zeros(2, dtype=np.int64),
                  np.array([39.0, 40.0]), np.ones(2, bool))  # fmt: skip
    wall_clock = 1.8e9
    young, old = (
        node_step(heard, OwnRole(False, mid, None, age), wall_clock, params, box)
        for age in (0.0, math.inf)
    )
    assert is_opening(params, 0.0) and not is_opening(params, math.inf)
    assert np.allclose(young.f_circle, 0.0) and np.linalg.norm(old.f_circle) > 0.0
    # compact, it sits on its site already; open, its site is a lattice step out (57 m)
    assert np.linalg.norm(young.f_formation) < 1e-6
    assert old.f_formation[0] / params.eta_a == pytest.approx(params.rho - 20.0)
    assert old.f_formation[1] == pytest.approx(0.0)


@pytest.mark.parametrize("far", [1e22, -1e22, 1e300])
def test_a_neighbour_with_an_absurd_centre_claims_no_site(live_coverage, far):
    """A heard centre so far off that its site number would not fit an integer is ignored
    (it once indexed outside the claims window), in the open net as in the compact one."""
    params, box = live_coverage.flown_params(), live_coverage.field_box()
    mid = ((box.x_min + box.x_max) / 2, (box.y_min + box.y_max) / 2)
    pos = np.array([(mid[0] + 10.0, mid[1]), mid, (mid[0] + 30.0, mid[1] + 5.0)])  # on site 0
    centres = pos.copy()
    ids, channel = np.array([1, 0, 2]), np.zeros(3, dtype=np.int64)
    cohesion, alive = np.array([39.0, 40.0, 39.0]), np.ones(3, bool)
    for age in (0.0, math.inf):
        own = OwnRole(False, mid, None, age)
        clean = node_step(Heard(ids[:2], pos[:2], centres[:2], channel[:2], cohesion[:2],
                                alive[:2]), own, 100.0, params, box)  # fmt: skip
        centres[2] = (far, far)
        odd = node_step(Heard(ids, pos, centres, channel, cohesion, alive), own, 100.0,
                        params, box)  # fmt: skip
        centres[2] = pos[2]
        assert np.array_equal(odd.centre, clean.centre) and np.isfinite(odd.pos).all()
