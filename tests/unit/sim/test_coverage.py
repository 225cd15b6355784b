"""Coverage mode (SPEC 11, ``vf-coverage``) at the paper's setup: the network opens from
the 500 m deployment square into a square lattice at rho_c = 0.995 R_comm that fills the
field, stays connected, and detects more events than the paper's vf and the correlated
random walk on the same seeds; relocation, split and merge work in coverage mode too.
Runs are deterministic, so each bound is checked on fixed seeds."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from swarmctl.core.events import EventModel
from swarmctl.sim.mission import MissionPlan, run_mission
from swarmctl.sim.runner import Simulation, simulate

SEEDS = range(4)


def nearest(centres: np.ndarray) -> np.ndarray:
    return cKDTree(centres).query(centres, k=2)[0][:, 1]


def test_the_net_opens_into_a_square_lattice_that_fills_the_field(paper):
    sim = Simulation(paper, "vf-coverage", SEEDS)
    sim.run(300)
    rho = paper.vf_params(coverage=True).rho
    assert sim.connected[sim.k - 1].all()
    for w in SEEDS:
        centres = sim.swarm.centre[sim.swarm.rows_of(w)]
        assert np.median(nearest(centres)) == pytest.approx(rho, abs=0.5), w
        sites = np.round((centres - centres[0]) / rho)
        off = np.abs(centres - (centres[0] + sites * rho)).max(axis=1)
        # the field holds 7 x 7 sites at 199 m: 50 drones leave one spare, going round
        assert (off < 1.0).sum() >= 49, (w, off)  # the others sit on the lattice
        assert len({tuple(s) for s in sites[off < 1.0]}) == 49, w  # every site taken
        assert np.allclose(centres[0], [750.0, 750.0])  # the root in the middle of it


def test_coverage_detects_more_than_vf_and_the_correlated_walk_and_stays_connected(paper):
    coverage = simulate(paper, "vf-coverage", EventModel.STATIC, SEEDS).result
    vf = simulate(paper, "vf", EventModel.STATIC, SEEDS).result
    walk = simulate(paper, "rw-correlated", EventModel.STATIC, SEEDS).result
    gain_vf = np.subtract(coverage.edr, vf.edr)
    gain_walk = np.subtract(coverage.edr, walk.edr)
    assert (gain_vf > 0.05).all(), gain_vf  # paired, seed by seed
    assert gain_walk.mean() > 0.05 and (gain_walk > 0).all(), gain_walk
    assert coverage.edr_mean >= 0.88, coverage.edr
    assert min(coverage.connected_fraction) >= 0.98, coverage.connected_fraction
    assert max(walk.connected_fraction) < 0.1  # the walk's detections never reach the GCS


def test_no_drone_ever_flies_faster_than_s_max_in_coverage_mode(paper):
    # the opening gives the local step the whole budget (nobody circles); once open the
    # circle and local steps take half each: S_max dT_m per period all along
    sim = Simulation(paper, "vf-coverage", SEEDS)
    sim.run(150)
    steps = np.linalg.norm(np.diff(sim.tracks, axis=0), axis=-1)
    budget = paper.uav.speed_m_s * paper.sim.dt_s
    assert steps.max() <= budget + 1e-9, steps.max()
    assert steps[20:50].max() > 0.9 * budget  # the opening really uses it


def test_a_relocation_ordered_while_the_net_opens_waits_until_it_is_open(paper):
    sim = Simulation(paper, "vf-coverage", [0])
    sim.run(5)
    sim.swarm.relocate(0, 0, (900.0, 750.0))
    sim.run(40)  # still opening (10 s hold + 38 s at 3.4 m/s)
    assert np.allclose(sim.swarm.centre[0], [750.0, 750.0])  # the root went to the middle
    sim.run(100)
    moved = sim.swarm.centre[0][0] - 750.0
    assert 0.0 < moved < 150.0  # on its way, at relocate_speed, carrying the block
    assert sim.connected[45:100, 0].all()


@pytest.fixture(scope="module")
def story(paper):
    """Form, relocate 500 m east, split 20 toward a second site, merge: in coverage mode."""
    cfg = paper.with_overrides({"field.x_size_m": 5000, "field.y_size_m": 4000})
    return run_mission(cfg, range(6), MissionPlan(), algorithm="vf-coverage")


def test_coverage_relocation_carries_the_block_connected_every_period(story):
    assert story.relocation_connected.all()
    root = story.root_id
    for w in range(6):
        before, after = story.formed[w], story.relocated[w]
        assert np.allclose(after[root] - before[root], [500.0, 0.0])
        assert np.allclose(after - before, [500.0, 0.0], atol=1.0), w  # the block, rigidly


def test_coverage_split_leaves_two_connected_networks_apart(story, paper):
    assert story.split_connected[-100:].all()
    for w in range(6):
        assert story.split_gap(w) > paper.uav.comm_range_m, w
        assert story.wrong_side(w) == 0, w
        new_root = story.plans[w].new_root
        assert np.linalg.norm(story.split_centres[w][new_root] - story.areas[w]) < 1e-6


def test_coverage_merge_makes_one_lattice_again(story, paper):
    sim, conn = story.sim, story.merge_connected
    rho = paper.vf_params(coverage=True).rho
    for w in range(6):
        rows = sim.swarm.rows_of(w)
        assert (sim.swarm.channel[rows] == story.root_id).all()
        first = int(np.argmax(conn[:, w]))
        assert conn[:, w].any() and first < 300, (w, first)
        assert conn[first:, w].mean() >= 0.8, (w, conn[first:, w].mean())  # 0.84-0.93 seen
        assert np.median(nearest(sim.swarm.centre[rows])) == pytest.approx(rho, abs=0.5)
    # merged drones hop into the block's free sites; an axis hop at 0.995 R_comm leaves
    # the hopping drone out of range for a few seconds (docs/coverage.md), then it is one network
    assert conn[-100:].all()
