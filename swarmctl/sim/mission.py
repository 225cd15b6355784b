"""A scripted mission in the simulator: form, relocate, split toward a second site, merge
(``vf`` or ``vf-coverage``).

Used by the tests (tests/unit/sim/test_scenarios.py) and by the design comparison
(benchmarks/tuning.py), so both judge exactly the same flight.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from swarmctl.config import Config
from swarmctl.core.network import SplitPlan
from swarmctl.sim.runner import Simulation


@dataclass(frozen=True)
class MissionPlan:
    form_s: float = 300.0
    relocate_m: float = 500.0  # root moved this far east
    settle_s: float = 200.0  # after the root arrives
    split_beyond_edge_m: float = 600.0  # second site: this far east of the network's edge
    split_count: int = 20
    split_s: float = 900.0
    merge_s: float = 600.0

    def duration(self, relocate_speed: float) -> float:
        moving = self.relocate_m / relocate_speed
        return self.form_s + moving + self.settle_s + self.split_s + self.merge_s


@dataclass
class MissionLog:
    """What each phase left behind, per world (seed)."""

    formed: list[np.ndarray] = field(default_factory=list)  # centres after forming
    relocation_connected: np.ndarray | None = None  # (periods, worlds)
    relocated: list[np.ndarray] = field(default_factory=list)  # centres after relocation
    plans: list[SplitPlan] = field(default_factory=list)
    areas: list[tuple[float, float]] = field(default_factory=list)
    split_connected: np.ndarray | None = None
    split_channels: list[np.ndarray] = field(default_factory=list)  # channel per node
    split_pos: list[np.ndarray] = field(default_factory=list)
    split_centres: list[np.ndarray] = field(default_factory=list)
    merge_connected: np.ndarray | None = None
    sim: Simulation | None = None
    root_id: int = 0  # the original root (node ids are row indices within a world)

    def root_offset(self, centres: np.ndarray) -> float:
        """Distance from the root's centre to the centroid of the other centres."""
        others = np.delete(centres, self.root_id, axis=0)
        return float(np.linalg.norm(others.mean(axis=0) - centres[self.root_id]))

    def reach(self, centres: np.ndarray) -> float:
        """Distance from the root's centre to the farthest centre."""
        return float(np.linalg.norm(centres - centres[self.root_id], axis=1).max())

    def split_gap(self, w: int) -> float:
        """Smallest distance between drones of the two networks after the split phase."""
        ch, pos = self.split_channels[w], self.split_pos[w]
        new = ch == self.plans[w].new_root
        return float(cKDTree(pos[~new]).query(pos[new])[0].min())

    def wrong_side(self, w: int) -> int:
        """Members closer to the other network's root than to their own, after the split."""
        ch, c = self.split_channels[w], self.split_centres[w]
        new = ch == self.plans[w].new_root
        d_old = np.linalg.norm(c - self.relocated[w][self.root_id], axis=1)
        d_new = np.linalg.norm(c - c[self.plans[w].new_root], axis=1)
        return int((new & (d_old < d_new)).sum() + (~new & (d_new < d_old)).sum())


def run_mission(
    config: Config, seeds: Sequence[int], plan: MissionPlan | None = None, algorithm: str = "vf"
) -> MissionLog:
    """Fly ``plan`` on every seed at once; the config's field must leave room to move.

    Node ids are row indices within a world, so ``centres[root_id]`` is the root's."""
    plan = plan or MissionPlan()
    speed = config.vf.relocate_speed_m_s
    cfg = config.with_overrides({"sim.duration_s": plan.duration(speed)})
    sim = Simulation(cfg, algorithm, seeds)
    root = cfg.uav.root_id
    swarm, worlds, log = sim.swarm, range(len(seeds)), MissionLog(sim=sim, root_id=root)

    def centres() -> list[np.ndarray]:
        return [swarm.centre[swarm.rows_of(w)].copy() for w in worlds]

    sim.run(plan.form_s)
    log.formed = centres()
    for w in worlds:
        x, y = log.formed[w][root]
        swarm.relocate(w, root, (x + plan.relocate_m, y))
    k = sim.k
    sim.run(sim.t + plan.relocate_m / speed + plan.settle_s)
    log.relocation_connected = sim.connected[k : sim.k].copy()
    log.relocated = centres()
    for w in worlds:
        c = log.relocated[w]
        log.areas.append((float(c[:, 0].max() + plan.split_beyond_edge_m), float(c[root, 1])))
        log.plans.append(
            swarm.split(w, root, log.areas[-1], plan.split_count, cfg.uav.comm_range_m)
        )
    k = sim.k
    sim.run(sim.t + plan.split_s)
    log.split_connected = sim.connected[k : sim.k].copy()
    log.split_channels = [swarm.channel[swarm.rows_of(w)].copy() for w in worlds]
    log.split_pos = [swarm.pos[swarm.rows_of(w)].copy() for w in worlds]
    log.split_centres = centres()
    for w in worlds:
        swarm.merge(w, log.plans[w].new_root, root)
    k = sim.k
    sim.run()
    log.merge_connected = sim.connected[k : sim.k].copy()
    return log
