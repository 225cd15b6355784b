"""Gains per phase and the merge's approach (docs/tuning.md "Cohesion while monitoring").

Members monitor at the weak cohesion bound eta_s; their root's beacon announces the
strong one (eta_s_gather) while it relocates and for gather_s after a split. A merge
moves the arriving network to the other as one (its root relocates) and joins the
channels once they are within rho of each other.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from swarmctl.sim.runner import Simulation


@pytest.fixture
def wide(paper):
    return paper.with_overrides(
        {"field.x_size_m": 5000, "field.y_size_m": 4000, "sim.duration_s": 3000}
    )


def bounds_of(sim):
    return sim.swarm.root_view()[2]


def test_members_monitor_at_eta_s_and_gather_while_their_root_relocates(wide):
    sim = Simulation(wide, "vf", [0])
    sim.run(200)
    assert np.isnan(bounds_of(sim)).all()  # no command: everybody monitors (eta_s = 0.3)
    x, y = sim.swarm.centre[0]
    sim.swarm.relocate(0, 0, (x + 40.0, y))  # 20 s at 2 m/s
    assert (bounds_of(sim) == wide.vf.eta_s_gather).all()
    sim.run(sim.t + 25)
    assert np.allclose(sim.swarm.centre[0], [x + 40.0, y])
    assert np.isnan(bounds_of(sim)).all()  # arrived: monitoring again


def test_both_roots_of_a_split_gather_for_gather_s(wide):
    sim = Simulation(wide, "vf", [0])
    sim.run(200)
    x, y = sim.swarm.centre[0]
    plan = sim.swarm.split(0, 0, (x + 900.0, y), 10, wide.uav.comm_range_m)
    sim.run(sim.t + 100)  # the new root is still on its way: 900 m at 2 m/s
    assert (bounds_of(sim) == wide.vf.eta_s_gather).all()
    sim.run(sim.t + wide.vf.gather_s)  # long arrived, and gather_s over
    assert np.isnan(bounds_of(sim)).all()
    assert (sim.swarm.channel == plan.new_root).sum() == 10


def split_apart(wide, count=15):
    sim = Simulation(wide, "vf", [0])
    sim.run(200)
    x, y = sim.swarm.centre[0]
    plan = sim.swarm.split(0, 0, (x + 1500.0, y), count, wide.uav.comm_range_m)
    sim.run(sim.t + 900)
    return sim, plan.new_root


def test_a_merge_carries_the_network_over_and_joins_within_rho(wide):
    sim, new = split_apart(wide)
    swarm = sim.swarm
    swarm.merge(0, new, 0)
    assert (swarm.channel == new).sum() == 15  # not joined yet: far apart
    assert np.allclose(swarm.target[new], swarm.centre[0])  # its root heads for root 0
    rho = wide.vf.rho_m
    gaps = []
    while (swarm.channel == new).any():
        mine, theirs = swarm.pos[swarm.channel == new], swarm.pos[swarm.channel == 0]
        gaps.append(cKDTree(theirs).query(mine)[0].min())
        sim.step()
    assert len(gaps) > 50 and min(gaps[:-1]) > rho >= gaps[-1]  # joined at the first contact
    assert swarm.is_root.sum() == 1 and swarm.is_root[0]
    assert np.isnan(np.delete(swarm.target, 0, axis=0)).all()  # no stale target
    assert sim.connected[sim.k - len(gaps) : sim.k].all()  # two networks, then one


def test_a_relocate_calls_off_an_approaching_merge(wide):
    sim, new = split_apart(wide)
    swarm = sim.swarm
    swarm.merge(0, new, 0)
    elsewhere = (float(swarm.centre[new][0]), float(swarm.centre[0][1]) + 300.0)
    swarm.relocate(0, new, elsewhere)
    sim.run(sim.t + 300)
    assert (swarm.channel == new).sum() == 15 and not swarm.merging
    assert np.allclose(swarm.centre[new], elsewhere)


def test_coverage_mode_merges_at_once(paper):
    cfg = paper.with_overrides({"field.x_size_m": 5000, "field.y_size_m": 4000})
    sim = Simulation(cfg, "vf-coverage", [0])
    sim.run(100)
    plan = sim.swarm.split(0, 0, (4000.0, 2000.0), 10, cfg.uav.comm_range_m)
    sim.run(sim.t + 10)
    sim.swarm.merge(0, plan.new_root, 0)
    assert (sim.swarm.channel == 0).all() and not sim.swarm.merging


def test_an_approach_whose_destination_root_is_lost_is_called_off(wide):
    sim, new = split_apart(wide)
    sim.swarm.merge(0, new, 0)
    sim.run(sim.t + 10)
    sim.swarm.alive[0] = False  # the destination's root goes silent mid-approach
    sim.run(sim.t + 5)
    assert not sim.swarm.merging and np.isnan(sim.swarm.target[new]).all()  # it stops
    assert (sim.swarm.channel == new).sum() == 15


def test_a_network_whose_root_is_lost_on_the_way_joins_at_once(wide):
    sim, new = split_apart(wide)
    sim.swarm.merge(0, new, 0)
    sim.run(sim.t + 10)
    sim.swarm.alive[new] = False
    sim.step()
    assert not sim.swarm.merging
    assert (sim.swarm.channel[sim.swarm.alive] == 0).all()  # its members follow root 0


def test_a_merge_into_a_merging_network_follows_it_into_its_destination(wide):
    sim, new = split_apart(wide, count=20)
    swarm = sim.swarm
    x, y = swarm.centre[new]
    third = swarm.split(0, new, (x, y + 1200.0), 8, wide.uav.comm_range_m).new_root
    sim.run(sim.t + 700)
    swarm.merge(0, third, new)  # third -> new, then new -> 0
    swarm.merge(0, new, 0)
    for _ in range(900):
        if (swarm.channel == 0).all():
            break
        sim.step()
    assert (swarm.channel == 0).all() and swarm.is_root.sum() == 1 and not swarm.merging


def test_a_split_during_the_approach_calls_the_merge_off(wide):
    sim, new = split_apart(wide)
    sim.swarm.merge(0, new, 0)
    sim.run(sim.t + 10)
    x, y = sim.swarm.centre[new]
    sim.swarm.split(0, new, (x, y + 600.0), 5, wide.uav.comm_range_m)
    assert not sim.swarm.merging and np.isnan(sim.swarm.target[new]).all()
