"""Partitions heal by themselves: 20 agents flying sitl_mock PX4 vehicles over a Zenoh router.

Each agent has its own session seen through a ``FaultyTransport`` (swarmctl.gossip.faulty),
so a cut can be placed between drones by where they are: a wall across the formation that
no message crosses (the two sides fixed by the drones' circle centres when it goes up), as
if the drones on either side were out of each other's radio range.
One fleet serves the module's tests in order (cut and heal, then a split kept apart and
joined once relocated), on configs/live.yaml's scale (rho 57 m, R_comm 60 m).

Bounds stated here (docs/agent.md, "Partitions heal"): the half without the root elects
its own within root_timeout_s + neighbour_timeout_s + 3 s of the cut (a first election may
pick a drone beyond the wall whose state is not yet stale: it is given root_timeout_s to be
heard, then the half elects again); once the wall is gone, one root for the
whole fleet within 5 s (the beacons of both roots reach every drone within a state period;
the better claim wins, SPEC 6), and the lattice formed again within 60 s.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from swarmctl.agent.runtime import Phase
from swarmctl.config import load_config
from swarmctl.gcs.observe import connected
from swarmctl.gcs.station import GroundStation
from swarmctl.gossip.faulty import GossipFaults, middle_gap, wall
from tests.integration.test_agents import centres, nearest, positions
from tests.live import Flight, flying

pytestmark = pytest.mark.timeout(300)
N = 20
CONFIG = load_config("configs/live.yaml").with_overrides(
    {"agent.auto_takeoff": True, "agent.altitude_m": 10, "agent.layer_step_m": 2}
)
RHO, R_COMM = CONFIG.vf.rho_m, CONFIG.uav.comm_range_m
ELECTED_WITHIN = CONFIG.agent.root_timeout_s + CONFIG.gossip.neighbour_timeout_s + 3
FAULTS = GossipFaults()


@pytest.fixture(scope="module")
def flight() -> Iterator[Flight]:
    FAULTS.cut = None
    with flying(CONFIG, N, faults=FAULTS, monitoring_within_s=90) as f:
        yield f


def formed(agents) -> bool:
    """The formation tests' criterion: centres at lattice spacing, drones connected."""
    c = centres(agents)
    return abs(np.median(nearest(c)) - RHO) <= 0.15 * RHO and connected(positions(agents), R_COMM)


def roots(agents) -> set[int]:
    return {a.node_id for a in agents if a.membership.is_root}


def one_network(agents) -> bool:
    r = roots(agents)
    return len(r) == 1 and {(a.membership.channel, a.membership.root_id) for a in agents} == {
        (agents[0].membership.channel, *r)
    }


def views(agents) -> list[tuple]:
    """Each drone's phase, centre, channel, root and epoch: what a failure shows."""
    return [(a.node_id, a.phase.value, a.centre, a.membership.channel, a.membership.root_id,
             a.membership.epoch) for a in agents]  # fmt: skip


def test_a_fleet_cut_in_two_keeps_flying_and_heals_into_one_network(flight):
    agents = flight.fleet.agents
    flight.wait(lambda: formed(agents), 60)
    assert one_network(agents) and roots(agents) == {0}
    x0 = middle_gap(centres(agents)[:, 0])
    east = {a.node_id: a.centre[0] >= x0 for a in agents}  # the halves, fixed by the cut
    FAULTS.cut = wall(x0, {a.node_id: a.centre for a in agents})
    cut_at = time.monotonic()

    def two_halves() -> bool:
        r = roots(agents)
        return len(r) == 2 and {east[i] for i in r} == {True, False} and all(
            a.membership.root_id in r and east[a.membership.root_id] == east[a.node_id]
            for a in agents
        )

    took = flight.wait(two_halves, ELECTED_WITHIN + 5)
    assert took <= ELECTED_WITHIN, took
    assert FAULTS.counters["cut"] > 0
    end = time.monotonic() + 8.0  # both halves keep monitoring, each around its root
    while time.monotonic() < end:
        assert all(a.phase is Phase.MONITORING for a in agents), views(agents)
        flight.sleep(0.5)
    assert two_halves(), views(agents)
    cut_for = time.monotonic() - cut_at

    FAULTS.cut = None
    healed = flight.wait(lambda: one_network(agents), 5.0, step_s=0.1)
    flight.sleep(3)
    assert one_network(agents)  # and it stays one
    reformed = flight.wait(lambda: formed(agents), 60)
    assert all(a.phase is Phase.MONITORING for a in agents)
    print(f"cut for {cut_for:.1f} s; one root {healed:.1f} s after; formed {reformed:.1f} s")


def test_a_split_network_stays_apart_until_relocated_then_joins_the_older(flight):
    agents = flight.fleet.agents
    station = GroundStation(flight.fleet.observer, CONFIG)
    channel = agents[0].membership.channel
    pos = positions(agents)
    # an area just outside the formation's east edge: the split's leaves are already there
    edge = int(np.argmax(pos[:, 0]))
    area = (float(pos[edge, 0] + 10.0), float(pos[edge, 1]))
    out = flight.loop.run(station.split(channel, area, 5), 60)
    assert out.ok, out
    new = out.channel
    split = [a for a in agents if a.membership.channel == new]
    rest = [a for a in agents if a.membership.channel == channel]
    assert len(split) == 5 and len(rest) == N - 5
    root = agents[new]
    assert root.membership.is_root and root.membership.apart
    flight.wait(lambda: root.membership.target is None, 60)  # arrived

    def gap() -> float:
        a, b = positions(split), positions(rest)
        return float(np.sqrt(((a[:, None] - b[None]) ** 2).sum(axis=2)).min())

    end, closest = time.monotonic() + 10.0, np.inf
    while time.monotonic() < end:  # in reach of each other, and still two networks
        closest = min(closest, gap())
        assert {a.membership.channel for a in split} == {new}
        assert {a.membership.channel for a in rest} == {channel}
        flight.sleep(0.5)
    assert closest <= R_COMM, closest

    # a new relocation (where it is) ends the split: the younger network joins the older
    here = root.centre
    ack = flight.loop.run(station.relocate(new, (here[0] + 1.0, here[1])), 30)
    assert ack.ok, ack
    joined = flight.wait(
        lambda: {a.membership.channel for a in agents} == {channel} and one_network(agents), 20
    )
    assert roots(agents) == roots(rest)  # the older network's root leads
    print(f"joined {joined:.1f} s after the relocation")
