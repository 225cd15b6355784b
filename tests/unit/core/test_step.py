"""The agent's one-row step is bit-for-bit the simulator's row for the same situation."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from swarmctl.core.forces import cohesion_value
from swarmctl.core.network import neighbour_csr
from swarmctl.core.step import Heard, OwnRole, Rows, node_step, vf_step
from swarmctl.sim.runner import Simulation


@pytest.fixture(scope="module")
def mid_flight(paper):
    """Seed 3 after 40 s of forming, then split, a relocation target and a dead drone."""
    sim = Simulation(paper, "vf", [3])
    sim.run(40)
    swarm = sim.swarm
    swarm.split(0, 0, (1200.0, 1200.0), 12, paper.uav.comm_range_m)
    swarm.relocate(0, 0, (600.0, 700.0))
    swarm.alive[17] = False
    sim.run(45)
    return sim


def batch_step(paper, sim, params):
    """The whole swarm's step, built by hand from the core functions."""
    s = sim.swarm
    root_centre, root_target, bound = s.root_view()
    cohesion = cohesion_value(s.centre, root_centre, s.is_root, params.c_max, params.d_max)
    ptr, idx = neighbour_csr(s.pos, s.key(), s.alive, s.ids, paper.uav.comm_range_m, len(s.ids))
    rows = Rows(s.ids, s.pos, s.centre, cohesion, s.is_root, root_centre, root_target, bound)
    step = vf_step(rows, ptr, idx, sim.t, params, paper.field_box())
    return step, cohesion, root_centre, root_target, bound, np.diff(ptr)


@pytest.mark.parametrize("locked", [True, False])
def test_node_step_equals_batch_row(paper, mid_flight, locked):
    params = paper.vf_params()._replace(phase_locked=locked)
    s, t = mid_flight.swarm, mid_flight.t
    batch, cohesion, root_centre, root_target, bound, degree = batch_step(paper, mid_flight, params)
    rng = np.random.default_rng(0)
    checked = 0
    for i in np.flatnonzero(s.alive):
        heard = rng.permutation(np.flatnonzero(np.arange(len(s.ids)) != i))  # any order
        rows = np.concatenate([[i], heard])
        heard_rows = Heard(s.ids[rows], s.pos[rows], s.centre[rows], s.channel[rows],
                           cohesion[rows], s.alive[rows])  # fmt: skip
        role = OwnRole(bool(s.is_root[i]), root_centre[i], root_target[i], cohesion_bound=bound[i])
        mine = node_step(heard_rows, role, t, params, paper.field_box())
        for field in batch._fields:
            assert np.array_equal(getattr(mine, field), getattr(batch, field)[i]), (i, field)
        assert mine.cohesion == cohesion[i] and mine.neighbours == degree[i], i
        checked += 1
    assert checked == 49
    # the situation really exercised every term: two channels, a moving root, formation
    assert len(set(s.channel.tolist())) == 2 and np.isfinite(root_target).any()
    assert np.isfinite(bound).sum() > 40  # the split's two networks gather (eta_s_gather)
    assert (np.linalg.norm(batch.f_formation, axis=1) > 0).sum() > 40
    assert (np.linalg.norm(batch.f_cohesion, axis=1) > 0).sum() > 40


def test_batch_step_is_what_the_simulator_flies(paper, mid_flight):
    """The hand-built batch call above is exactly the simulator's VF stepper."""
    batch, *_ = batch_step(paper, mid_flight, paper.vf_params())
    s = copy.deepcopy(mid_flight.swarm)
    dead_before = s.pos[~s.alive].copy()
    mid_flight.stepper.step(s, mid_flight.t)
    assert np.array_equal(s.pos[s.alive], batch.pos[s.alive])
    assert np.array_equal(s.centre[s.alive], batch.centre[s.alive])
    assert np.array_equal(s.pos[~s.alive], dead_before)  # a silent drone stays where it was


def test_untrustworthy_rows_change_nothing(paper, mid_flight):
    """Echoes of itself, repeated ids, NaN records and dead rows are ignored."""
    params, s, t = paper.vf_params(), mid_flight.swarm, mid_flight.t
    root_centre, root_target, _ = s.root_view()
    cohesion = cohesion_value(s.centre, root_centre, s.is_root, params.c_max, params.d_max)
    i = 5
    clean = np.concatenate([[i], np.flatnonzero(np.arange(len(s.ids)) != i)])
    role = OwnRole(bool(s.is_root[i]), root_centre[i], root_target[i])

    def step(rows, pos, centre, coh, alive):
        heard = Heard(s.ids[rows], pos, centre, s.channel[rows], coh, alive)
        return node_step(heard, role, t, params, paper.field_box())

    ref = step(clean, s.pos[clean], s.centre[clean], cohesion[clean], s.alive[clean])
    neighbour = int(idx_of_neighbour(s, i, paper.uav.comm_range_m))
    junk = np.array([i, neighbour, neighbour])  # echo of itself, twice the same neighbour
    rows = np.concatenate([clean, junk])
    pos = np.concatenate([s.pos[clean], s.pos[junk] + [[0.0, 1.0], [3.0, 0.0], [np.nan, 0.0]]])
    centre = np.concatenate([s.centre[clean], s.centre[junk] + 1.0])
    coh = np.concatenate([cohesion[clean], [np.nan, 0.0, 1.0]])
    alive = np.concatenate([s.alive[clean], [True, True, True]])
    got = step(rows, pos, centre, coh, alive)
    for field in ref._fields:
        assert np.array_equal(getattr(got, field), getattr(ref, field)), field
    assert got.neighbours == ref.neighbours > 0  # the junk rows were not counted
    with pytest.raises(ValueError, match="own position"):
        bad = s.pos[clean].copy()
        bad[0, 0] = np.nan
        step(clean, bad, s.centre[clean], cohesion[clean], s.alive[clean])


def idx_of_neighbour(swarm, i, r_comm):
    ptr, idx = neighbour_csr(swarm.pos, swarm.key(), swarm.alive, swarm.ids, r_comm, len(swarm.ids))
    assert ptr[i + 1] > ptr[i]
    return idx[ptr[i]]
