"""Batch simulation of the paper's scenario: many seeds stepped together as one swarm.

Each seed owns three independent random streams (deployment, events, motion) spawned from
``np.random.SeedSequence(seed)``, so a seed gives the same numbers whether it runs alone
or in a batch, and every algorithm of one seed faces the same deployment and events.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from swarmctl.config import Config
from swarmctl.core.events import EventModel, EventSet, detect_events, event_detection_ratio
from swarmctl.core.network import component_labels, keys_connected
from swarmctl.core.seeds import seed_streams
from swarmctl.sim.algorithms import ALGORITHMS, unusable
from swarmctl.sim.swarm import Gathering, Swarm


def deploy_positions(config: Config, rng: np.random.Generator) -> np.ndarray:
    """Fig. 8: uniform in a square of side ``deploy_square_m`` at the field centre."""
    mid = np.array([config.field.x_size_m, config.field.y_size_m]) / 2
    half = config.uav.deploy_square_m / 2
    return rng.uniform(mid - half, mid + half, size=(config.uav.count, 2))


MEMORY_LIMIT_BYTES = 8 * 2**30
"""Refuse a batch whose tracks and events would not fit comfortably in memory."""


class TooLarge(ValueError):
    """A batch that would need more memory than ``MEMORY_LIMIT_BYTES``; nothing was run."""


def periods(config: Config) -> int:
    """Number of whole periods dT_m in T_sim (samples never run past T_sim)."""
    return math.floor(config.sim.duration_s / config.sim.dt_s + 1e-9)


def check_size(config: Config, n_seeds: int) -> None:
    """Raise TooLarge before allocating a batch that cannot fit."""
    n, m = config.uav.count, config.events.count
    need = 8 * n_seeds * (2 * n * (periods(config) + 1) + 8 * m + 16 * n)
    if need > MEMORY_LIMIT_BYTES:
        raise TooLarge(
            f"{n_seeds} seeds x {n} UAVs x {periods(config) + 1} samples (+ {m} events) "
            f"would need {need / 2**30:.1f} GiB (limit {MEMORY_LIMIT_BYTES / 2**30:.0f} GiB): "
            "use fewer seeds, UAVs or a shorter sim.duration_s"
        )


class Simulation:
    """S seeds of one algorithm stepped together; tracks of every node at every period."""

    def __init__(self, config: Config, algorithm: str, seeds: Sequence[int]):
        if (why := unusable(config, algorithm)) is not None:
            raise ValueError(why)
        check_size(config, len(seeds))
        self.config = config
        self.seeds = list(seeds)
        streams = [seed_streams(s) for s in self.seeds]
        initial = np.stack([deploy_positions(config, d) for d, _, _ in streams])
        self.event_rngs = [e for _, e, _ in streams]
        vf = config.vf
        self.swarm = Swarm.deploy(
            initial, config.uav.root_id, config.field_box(), vf.circle_radius_m,
            Gathering(vf.eta_s_gather, vf.gather_s),  # the bound agents take: vf_params
        )  # fmt: skip
        self.stepper = ALGORITHMS[algorithm](config, [m for _, _, m in streams], self.swarm)
        self.dt = config.sim.dt_s
        self.n_steps = periods(config)
        s, n = len(self.seeds), config.uav.count
        self._tracks = np.empty((self.n_steps + 1, s, n, 2))  # filled as the run goes
        self._tracks[0] = self.swarm.pos.reshape(s, n, 2)
        self.connected = np.zeros((self.n_steps, s), dtype=bool)
        self.k = 0

    @property
    def t(self) -> float:
        return self.k * self.dt

    @property
    def times(self) -> np.ndarray:
        """Sample times so far, one per period: (k + 1,)."""
        return np.arange(self.k + 1) * self.dt

    @property
    def tracks(self) -> np.ndarray:
        """Drone positions at ``times``: (k + 1, seeds, nodes, 2)."""
        return self._tracks[: self.k + 1]

    def step(self) -> None:
        """One period dT_m for every world; records positions and connectivity."""
        if self.k >= self.n_steps:
            raise RuntimeError("simulation already ran its full duration")
        swarm = self.swarm
        ptr, idx = self.stepper.step(swarm, self.t)
        self.connected[self.k] = self._worlds_connected(ptr, idx)
        self.k += 1
        self._tracks[self.k] = swarm.pos.reshape(swarm.n_worlds, swarm.n_nodes, 2)

    def run(self, until_s: float | None = None) -> None:
        """Step until ``until_s`` (default: the configured duration, which it cannot pass)."""
        last = self.n_steps if until_s is None else round(until_s / self.dt)
        if last > self.n_steps:
            raise ValueError(
                f"cannot run to {until_s:g} s: sim.duration_s is {self.n_steps * self.dt:g} s"
            )
        while self.k < last:
            self.step()

    def _worlds_connected(self, ptr: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Per world: is every network (channel) of it one connected component?"""
        swarm = self.swarm
        keys, ok = keys_connected(component_labels(ptr, idx), swarm.key(), swarm.alive)
        out = np.ones(swarm.n_worlds, dtype=bool)
        np.logical_and.at(out, keys // swarm.n_nodes, ok)
        return out


@dataclass(frozen=True)
class RunResult:
    algorithm: str
    events: str
    seeds: list[int]
    edr: list[float]
    connected_fraction: list[float]
    wall_s: float

    @property
    def edr_mean(self) -> float:
        return float(np.mean(self.edr))

    @property
    def edr_ci95(self) -> float:
        return ci95_halfwidth(self.edr)

    @property
    def connected(self) -> float:
        """Share of periods in which every network was one component, over all seeds."""
        return sum(self.connected_fraction) / len(self.connected_fraction)

    def report(self) -> dict[str, object]:
        """The JSON object of ``swarmctl simulate --json``."""
        return {
            "algorithm": self.algorithm,
            "events": self.events,
            "seeds": self.seeds,
            "edr_mean": self.edr_mean,
            "edr_ci95": self.edr_ci95,
            "edr": self.edr,
            "connected_fraction": self.connected,
            "wall_s": self.wall_s,
        }

    def summary(self) -> str:
        """One line: the EDR with its interval over seeds, connectivity and run time."""
        n = len(self.seeds)
        spread = f" +/- {self.edr_ci95:.3f} (95% CI)" if n > 1 else " (one seed: no interval)"
        return (
            f"{self.algorithm}, {self.events} events, {n} seed{'s' if n > 1 else ''} "
            f"({self.seeds[0]}..{self.seeds[-1]}): EDR {self.edr_mean:.3f}{spread}; "
            f"networks connected in {100 * self.connected:.1f}% of periods; {self.wall_s:.2f} s"
        )


def ci95_halfwidth(values: Sequence[float]) -> float:
    """Half-width of the 95% t-interval of the mean (0 for a single value)."""
    n = len(values)
    if n < 2:
        return 0.0
    sem = float(np.std(values, ddof=1)) / math.sqrt(n)
    return float(stats.t.ppf(0.975, n - 1) * sem)


@dataclass(frozen=True)
class Outcome:
    """A finished batch: the simulation, its events per seed and what was detected."""

    sim: Simulation
    events: list[EventSet]
    detected: list[np.ndarray]
    result: RunResult


def simulate(config: Config, algorithm: str, model: EventModel, seeds: Sequence[int]) -> Outcome:
    """Run ``seeds`` as one batch for the configured duration and score the EDR."""
    started = time.perf_counter()
    sim = Simulation(config, algorithm, seeds)
    sim.run()
    events = [config.draw_events(model, rng) for rng in sim.event_rngs]
    times = sim.times
    r_s = config.uav.sensing_range_m
    detected = [detect_events(times, sim.tracks[:, w], ev, r_s) for w, ev in enumerate(events)]
    edr = [
        event_detection_ratio(d, ev, config.sim.duration_s)
        for d, ev in zip(detected, events, strict=True)
    ]
    result = RunResult(
        algorithm=algorithm,
        events=model.value,
        seeds=list(seeds),
        edr=edr,
        connected_fraction=sim.connected.mean(axis=0).tolist(),
        wall_s=time.perf_counter() - started,
    )
    return Outcome(sim, events, detected, result)
