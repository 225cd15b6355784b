"""Movement strategies the simulator can run, chosen by name from a small registry.

Each stepper advances every world of a ``Swarm`` by one period dT_m and returns the
communication graph (CSR) it saw at the start of the period, which the simulator uses
for the connectivity statistics. VF calls exactly the core functions an agent calls.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from swarmctl.config import Config
from swarmctl.core.baselines import (
    correlated_walk_step,
    random_walk_step,
    virfid_forces,
    virfid_step,
)
from swarmctl.core.forces import cohesion_value
from swarmctl.core.lattice import sight_range
from swarmctl.core.network import neighbour_csr
from swarmctl.core.step import Rows, vf_step
from swarmctl.sim.swarm import Swarm

Graph = tuple[np.ndarray, np.ndarray]


class Stepper(Protocol):
    def step(self, swarm: Swarm, t: float) -> Graph: ...


StepperFactory = Callable[[Config, Sequence[np.random.Generator], Swarm], Stepper]
ALGORITHMS: dict[str, StepperFactory] = {}


def register(name: str) -> Callable[[StepperFactory], StepperFactory]:
    def add(factory: StepperFactory) -> StepperFactory:
        ALGORITHMS[name] = factory
        return factory

    return add


def unusable(config: Config, name: str) -> str | None:
    """Why ``name`` cannot run on ``config`` (None: it can), checked before a run."""
    if name not in ALGORITHMS:
        return f"unknown algorithm {name!r}; known: {', '.join(ALGORITHMS)}"
    if name == "vf-coverage" and config.coverage is None:
        return "vf-coverage needs a coverage section in the config (see configs/paper.yaml)"
    return None


def usable(config: Config) -> list[str]:
    """Every algorithm ``config`` can run (vf-coverage needs its coverage section): a
    study's default, the curves of a figure."""
    return [a for a in ALGORITHMS if unusable(config, a) is None]


def comm_graph(swarm: Swarm, r_comm: float, by_id: bool = True) -> Graph:
    """Same-world, same-channel, alive nodes within R_comm (positions); ``by_id=False``
    when the graph only serves the connectivity statistics. (Also serves other ranges.)"""
    rows = swarm.pos.shape[0]
    return neighbour_csr(swarm.pos, swarm.key(), swarm.alive, swarm.ids, r_comm, rows, by_id)


@register("vf")
class VirtualForce:
    """The paper's scheme (SPEC sections 4-5)."""

    coverage = False

    def __init__(self, config: Config, rngs: Sequence[np.random.Generator], swarm: Swarm):
        self.params = config.vf_params(self.coverage)
        swarm.merge_by_approach = not self.coverage
        self.box = config.field_box()
        self.r_comm = config.uav.comm_range_m

    def step(self, swarm: Swarm, t: float) -> Graph:
        p = self.params
        swarm.settle_merges(p.rho)  # before the graph: it must see the channels joined
        ptr, idx = comm_graph(swarm, self.r_comm)
        root_centre, root_target, bound = swarm.root_view()
        cohesion = cohesion_value(swarm.centre, root_centre, swarm.is_root, p.c_max, p.d_max)
        rows = Rows(swarm.ids, swarm.pos, swarm.centre, cohesion, swarm.is_root, root_centre,
                    root_target, bound)  # fmt: skip
        sight = comm_graph(swarm, sight_range(p)) if p.square else None
        nxt = vf_step(rows, ptr, idx, t, p, self.box, sight)
        swarm.tick(p.dt)
        if swarm.alive.all():
            swarm.pos, swarm.centre = nxt.pos, nxt.centre
        else:  # silent drones stay where they were last seen
            live = swarm.alive
            swarm.pos[live] = nxt.pos[live]
            swarm.centre[live] = nxt.centre[live]
        return ptr, idx


@register("vf-coverage")
class CoverageForce(VirtualForce):
    """Coverage mode (SPEC 11): the same step on the square lattice of the coverage
    section, phase-locked orbits sized for its holes, opening from the deployment."""

    coverage = True


@register("virfid")
class VirFID:
    """Formation force on drone positions only, at its own hole-free lattice spacing."""

    def __init__(self, config: Config, rngs: Sequence[np.random.Generator], swarm: Swarm):
        self.cfg = config.baselines.virfid
        self.box = config.field_box()
        self.r_comm = config.uav.comm_range_m
        self.s_max = config.uav.speed_m_s
        self.dt = config.sim.dt_s

    def step(self, swarm: Swarm, t: float) -> Graph:
        ptr, idx = comm_graph(swarm, self.r_comm)
        cfg = self.cfg
        force, stiffness = virfid_forces(
            swarm.pos, swarm.ids, ptr, idx, cfg.rho_m, cfg.eta_a, cfg.eta_r
        )
        swarm.pos = virfid_step(
            swarm.pos, force, stiffness, self.s_max, self.dt, self.box, cfg.damped
        )
        return ptr, idx


class _Walk:
    def __init__(self, config: Config, rngs: Sequence[np.random.Generator], swarm: Swarm):
        self.rngs = list(rngs)
        self.box = config.field_box()
        self.r_comm = config.uav.comm_range_m
        self.step_m = config.uav.speed_m_s * config.sim.dt_s
        self.n = swarm.n_nodes

    def draw(self, sample: Callable[[np.random.Generator], np.ndarray]) -> np.ndarray:
        return np.concatenate([sample(rng) for rng in self.rngs])


@register("rw")
class RandomWalk(_Walk):
    """A new uniformly random heading every period, reflecting at the field boundary."""

    def step(self, swarm: Swarm, t: float) -> Graph:
        graph = comm_graph(swarm, self.r_comm, by_id=False)
        heading = self.draw(lambda rng: rng.uniform(0.0, 2 * math.pi, self.n))
        swarm.pos = random_walk_step(swarm.pos, heading, self.step_m, self.box)
        return graph


@register("rw-correlated")
class CorrelatedWalk(_Walk):
    """Keeps its heading up to a small normal turn per period; bounces off the walls."""

    def __init__(self, config: Config, rngs: Sequence[np.random.Generator], swarm: Swarm):
        super().__init__(config, rngs, swarm)
        self.sigma = math.radians(config.baselines.rw_correlated.turn_sigma_deg)
        self.heading = self.draw(lambda rng: rng.uniform(0.0, 2 * math.pi, self.n))

    def step(self, swarm: Swarm, t: float) -> Graph:
        graph = comm_graph(swarm, self.r_comm, by_id=False)
        turn = self.draw(lambda rng: rng.normal(0.0, self.sigma, self.n))
        swarm.pos, self.heading = correlated_walk_step(
            swarm.pos, self.heading, turn, self.step_m, self.box
        )
        return graph
