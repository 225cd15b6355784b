"""Ten agents flying sitl_mock PX4 vehicles over a Zenoh router, all on loopback, real time.

One fleet serves the tests of this module in order (they build on each other: form,
relocate, lose a member, lose the root, cut a vehicle link), to keep the module within a
few minutes. The scale is configs/live.yaml (rho 57 m, R_comm 60 m, S_max 10 m/s).

Tolerances: the live fleet is noisy where the simulator is not (telemetry at 10 Hz, a
first-order vehicle lag, force updates from positions up to 0.1 s old, drones starting
their VF loop up to a few seconds apart after staggered takeoffs), so formation criteria
are the simulator test's (median spacing within 10% of rho, no centres closer than
2 R_circle) with the median widened to 15%.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import TypeVar

import numpy as np
import pytest
from scipy.spatial import cKDTree

from swarmctl.agent.runtime import Phase
from swarmctl.config import load_config
from swarmctl.gcs.observe import connected
from swarmctl.gossip.messages import Action, Flag
from tests.live import Flight, flying

pytestmark = pytest.mark.timeout(240)
T = TypeVar("T")
N = 10
CONFIG = load_config("configs/live.yaml").with_overrides(
    {"agent.auto_takeoff": True, "agent.altitude_m": 10, "agent.layer_step_m": 2}
)
RHO, R_COMM, R_CIRCLE = CONFIG.vf.rho_m, CONFIG.uav.comm_range_m, CONFIG.vf.circle_radius_m
S_MAX = CONFIG.uav.speed_m_s


def centres(agents) -> np.ndarray:
    return np.array([a.centre for a in agents])


def positions(agents) -> np.ndarray:
    return np.array(
        [(a.link.latest.position.east_m, a.link.latest.position.north_m) for a in agents]
    )


def nearest(points: np.ndarray) -> np.ndarray:
    d, _ = cKDTree(points).query(points, k=2)
    return d[:, 1]


@pytest.fixture(scope="module")
def flight() -> Iterator[Flight]:
    with flying(CONFIG, N) as f:
        yield f


def test_ten_drones_take_off_and_form_a_connected_lattice(flight):
    agents = flight.fleet.agents
    flight.wait(lambda: all(a.link.latest is not None for a in agents), 30)
    flight.snapshots["homes"] = positions(agents)  # takeoff is vertical
    flight.wait(lambda: all(a.phase is Phase.MONITORING for a in agents), 60)
    start = time.monotonic()
    # formed: centres at lattice spacing and drones connected within R_comm
    flight.wait(
        lambda: (
            abs(np.median(nearest(centres(agents))) - RHO) <= 0.15 * RHO
            and connected(positions(agents), R_COMM)
        ),
        60,
    )
    flight.sleep(10)  # and it stays formed
    flight.formed_at = time.monotonic() - start
    c = centres(agents)
    nn = nearest(c)
    assert abs(np.median(nn) - RHO) <= 0.15 * RHO, nn
    assert nn.min() > 2 * R_CIRCLE, nn
    assert connected(positions(agents), R_COMM)
    assert all(a.membership.root_id == 0 and a.membership.channel == 0 for a in agents)
    flight.snapshots["formed"] = c


def test_live_formation_matches_the_simulator(flight):
    """The same start (the mock's grid homes) in the simulator for as long as the agents
    flew gives comparable spacing and extent (10% / 25%: the agents start their loops
    seconds apart and fly with a lag, the simulator all at once and exactly)."""
    from swarmctl.sim.runner import Simulation

    live, homes = flight.snapshots["formed"], flight.snapshots["homes"]
    cfg = CONFIG.with_overrides({"uav.count": N, "sim.duration_s": 200})
    sim = Simulation(cfg, "vf", [0])
    sim.swarm.pos[:] = homes
    sim.swarm.centre[:] = homes
    sim.run(round(flight.formed_at))
    simulated = sim.swarm.centre.copy()
    live_spacing, sim_spacing = np.median(nearest(live)), np.median(nearest(simulated))
    assert abs(live_spacing - sim_spacing) <= 0.1 * sim_spacing, (live_spacing, sim_spacing)

    def extent(c: np.ndarray) -> float:
        return float(np.linalg.norm(c - c[0], axis=1).max())

    assert abs(extent(live) - extent(simulated)) <= 0.25 * extent(simulated), (
        extent(live),
        extent(simulated),
    )


def test_each_force_update_is_explained_on_the_trace_topic(flight):
    traces = []

    async def listen() -> None:
        flight.fleet.observer.on_trace(traces.append)

    flight.loop.run(listen())
    flight.sleep(3.5)
    by_node = {t.node for t in traces}
    assert by_node == set(range(N)), by_node
    for t in traces:
        assert t.phase == Phase.MONITORING.value and t.neighbours >= 1
        assert math.hypot(*t.v_setpoint) <= S_MAX + 1e-9
        assert math.hypot(*t.f_circle) > 0  # every drone circles
    # formed, the VF step is mostly the circle's: S_max / 2 (eq. 9 saturated)
    circling = np.median([math.hypot(*t.v_vf) for t in traces])
    assert 0.7 * S_MAX / 2 <= circling <= 1.3 * S_MAX / 2, circling


def test_every_setpoint_the_vehicles_received_respected_s_max(flight):
    speeds = [flight.fleet.vehicle(i).ap.counters.max_setpoint_speed_h for i in range(N)]
    assert max(speeds) <= S_MAX + 1e-6, speeds
    assert max(speeds) > 0.5 * S_MAX  # they did fly (circling asks for S_max / 2 at least)


def test_the_network_follows_a_relocated_root(flight):
    agents = flight.fleet.agents
    before = centres(agents).mean(axis=0)
    root_centre = np.array(agents[0].centre)
    target = (float(root_centre[0] + 25.0), float(root_centre[1]))
    ack = flight.command(0, Action.RELOCATE, point=target)
    assert ack.ok, ack
    refused = flight.command(3, Action.RELOCATE, point=target)
    assert not refused.ok and "not the root" in refused.reason
    took = flight.wait(lambda: agents[0].membership.target is None, 60)
    assert took >= 25.0 / CONFIG.vf.relocate_speed_m_s - 2  # at relocate_speed, not a jump
    assert math.dist(agents[0].centre, target) < 1.0
    flight.wait(lambda: connected(positions(agents), R_COMM), 20)
    shift = centres(agents).mean(axis=0) - before
    assert 15.0 <= shift[0] <= 35.0 and abs(shift[1]) < 10.0, shift


def test_a_killed_member_is_dropped_and_the_lattice_closes(flight):
    victim = 9
    killed = time.monotonic()
    flight.loop.run(flight.fleet.kill(victim))
    others = [a for a in flight.live() if a.node_id != victim]
    flight.wait(lambda: all(victim not in {s.id for s in a.gossip.neighbours()} for a in others), 5)
    assert time.monotonic() - killed < 1.5  # its liveliness token, not the 3 s neighbour timeout
    flight.wait(
        lambda: (
            connected(positions(others), R_COMM)
            and abs(np.median(nearest(centres(others))) - RHO) <= 0.15 * RHO
        ),
        30,
    )


def test_killing_the_root_elects_one_agreed_new_root(flight):
    flight.loop.run(flight.fleet.kill(0))
    survivors = flight.live()
    roots = lambda: {a.node_id for a in survivors if a.membership.is_root}  # noqa: E731
    agreed = lambda: len(roots()) == 1 and {a.membership.root_id for a in survivors} == roots()  # noqa: E731
    took = flight.wait(agreed, CONFIG.agent.root_timeout_s + 2 + 3)
    assert took <= CONFIG.agent.root_timeout_s + 2, took
    new_root = roots().pop()
    flight.sleep(3)
    assert agreed() and roots() == {new_root}  # and it stays agreed
    beacon = flight.fleet.observer.beacon(0)
    assert beacon is not None and beacon.root == new_root


def test_a_vehicle_link_cut_holds_the_agent_and_it_rejoins(flight):
    agent = next(a for a in flight.live() if not a.membership.is_root)
    i = agent.node_id
    mock = flight.fleet.mock
    mock.call(mock.server.faults.kill, i)
    flight.wait(lambda: agent.phase is Phase.LINK_LOST, 10)
    flight.wait(lambda: i not in flight.fleet.observer.alive, 3)
    mock.call(mock.server.faults.revive, i)
    flight.wait(lambda: agent.phase is Phase.MONITORING, 20)
    flight.wait(lambda: i in flight.fleet.observer.alive, 3)
    assert agent.link.streaming


def test_low_battery_makes_a_drone_leave_and_return(flight):
    agent = next(a for a in flight.live() if not a.membership.is_root)
    i = agent.node_id
    mock = flight.fleet.mock
    mock.call(mock.server.faults.battery_failure, i, 10.0)
    leaving = lambda: any(  # noqa: E731
        s.id == i and s.flags & Flag.LEAVING for s in flight.fleet.observer.neighbours()
    )
    flight.wait(leaving, 10)
    flight.wait(lambda: agent.phase is Phase.RETURNING, CONFIG.agent.leave_announce_s + 5)
    others = [a for a in flight.live() if a.node_id != i]
    flight.wait(lambda: connected(positions(others), R_COMM), 30)
