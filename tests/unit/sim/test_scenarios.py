"""The VF network forms, relocates, splits and merges as SPEC sections 4 and 7 describe.

Relocation, split and merge run in a 5000 m x 4000 m field: 50 drones at rho = 190 m fill
most of the paper's 1500 m field, so moving a network there would only press it against
the geofence. Runs are deterministic, so each bound below is checked on six fixed seeds.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial import cKDTree

from swarmctl.core.network import Refused, component_labels, neighbour_csr
from swarmctl.sim.mission import MissionPlan, run_mission
from swarmctl.sim.runner import Simulation

SEEDS = range(6)


def nearest_centre_distances(centres: np.ndarray) -> np.ndarray:
    d, _ = cKDTree(centres).query(centres, k=2)
    return d[:, 1]


def test_fig8_deployment_forms_a_connected_lattice_at_rho(paper):
    seeds = range(10)
    sim = Simulation(paper, "vf", seeds)
    sim.run(300)
    assert sim.connected[sim.k - 1].all()  # comm graph connected at 300 s, every seed
    rho, r_circle = paper.vf.rho_m, paper.vf.circle_radius_m
    for w in seeds:
        nn = nearest_centre_distances(sim.swarm.centre[sim.swarm.rows_of(w)])
        assert abs(np.median(nn) - rho) <= 0.1 * rho, (w, np.median(nn))
        assert nn.min() > 2 * r_circle, (w, nn.min())


@pytest.fixture(scope="module")
def story(paper):
    """Form 300 s, relocate 500 m east, split 20 toward a second site, merge back."""
    cfg = paper.with_overrides({"field.x_size_m": 5000, "field.y_size_m": 4000})
    return run_mission(cfg, SEEDS, MissionPlan())


def test_relocation_keeps_the_network_connected_every_period(story):
    assert story.relocation_connected.all()


def test_relocated_members_gather_around_the_new_root_centre(story):
    # Bound: the network arrives at least as gathered around its root as it left. The
    # root moves the full 500 m; the members' centroid ends no farther from the root than
    # before plus 25 m (follow_root carries the lattice, cohesion keeps re-centring it),
    # and no member ends farther from the root than 110% of the farthest one before.
    root = story.root_id
    for w in SEEDS:
        before, after = story.formed[w], story.relocated[w]
        assert np.allclose(after[root] - before[root], [500.0, 0.0])
        offset_before, offset_after = story.root_offset(before), story.root_offset(after)
        assert offset_after <= offset_before + 25.0, (w, offset_before, offset_after)
        reach_before, reach_after = story.reach(before), story.reach(after)
        assert reach_after <= 1.1 * reach_before, (w, reach_before, reach_after)


def test_split_selects_30_plus_20_and_the_new_root_reaches_the_area(story):
    for w in SEEDS:
        plan, channel = story.plans[w], story.split_channels[w]
        root = story.root_id
        assert len(plan.members) == 20 and root not in plan.members
        assert (channel == plan.new_root).sum() == 20 and (channel == root).sum() == 30
        new_root_centre = story.split_centres[w][plan.new_root]
        assert np.linalg.norm(new_root_centre - np.array(story.areas[w])) < 1e-6


def test_split_gives_two_connected_networks_out_of_radio_range(story, paper):
    assert story.split_connected[-100:].all()  # both connected over the last 100 s
    for w in SEEDS:
        assert story.split_gap(w) > paper.uav.comm_range_m, w  # no radio link between them


def test_members_sit_on_their_own_side_after_the_split(story):
    assert [story.wrong_side(w) for w in SEEDS] == [0] * len(SEEDS)


def test_merge_makes_one_connected_network_again(story, paper):
    sim, conn = story.sim, story.merge_connected
    for w in SEEDS:
        rows = sim.swarm.rows_of(w)
        assert (sim.swarm.channel[rows] == story.root_id).all()
        assert sim.swarm.is_root[rows].sum() == 1 and sim.swarm.is_root[rows][story.root_id]
        targets = sim.swarm.target[rows]
        assert np.isnan(np.delete(targets, story.root_id, axis=0)).all()  # no stale targets
        first = int(np.argmax(conn[:, w]))
        assert conn[:, w].any() and first <= 300, (w, first)
        assert conn[first:, w].all()  # and it stays connected
    s = sim.swarm
    ptr, idx = neighbour_csr(s.pos, s.key(), s.alive, s.ids, paper.uav.comm_range_m, len(s.ids))
    assert len(set(component_labels(ptr, idx).tolist())) == len(SEEDS)


def test_refused_splits_and_relocations_change_nothing(paper):
    sim = Simulation(paper, "vf", [0])
    sim.run(100)
    swarm = sim.swarm
    before = copy.deepcopy(swarm)
    attempts = [
        (lambda: swarm.split(0, 0, (700.0, 700.0), 0, 200.0), "at least 1"),
        (lambda: swarm.split(0, 0, (700.0, 700.0), 49, 200.0), "fewer than 1"),
        (lambda: swarm.split(0, 7, (700.0, 700.0), 5, 200.0), "no live members"),
        (lambda: swarm.split(0, 0, (1490.0, 700.0), 5, 200.0), "outside the geofence"),
        (lambda: swarm.relocate(0, 0, (-10.0, 700.0)), "outside the geofence"),
        (lambda: swarm.merge(0, 0, 0), "into itself"),
    ]
    for attempt, reason in attempts:
        with pytest.raises(Refused, match=reason):
            attempt()
        for field in ("pos", "centre", "channel", "is_root", "alive", "target"):
            assert np.array_equal(getattr(swarm, field), getattr(before, field), equal_nan=True)


def test_same_seed_same_numbers_alone_or_in_a_batch(paper):
    for algorithm in ("vf", "vf-coverage", "virfid", "rw", "rw-correlated"):
        alone = Simulation(paper, algorithm, [3])
        alone.run(120)
        batch = Simulation(paper, algorithm, [1, 3, 5])
        batch.run(120)
        again = Simulation(paper, algorithm, [3])
        again.run(120)
        assert alone.tracks.shape == (121, 1, 50, 2)
        assert np.array_equal(alone.tracks[:, 0], batch.tracks[:, 1])
        assert np.array_equal(alone.tracks, again.tracks)
        assert not np.array_equal(batch.tracks[:, 0], batch.tracks[:, 2])
