"""The paper's evaluation (Figs. 11-13): EDR sweeps over UAV count, speed, event duration.

Every point is one batch of seeds run by ``runner.simulate``; points are independent
jobs, spread over worker processes. The same seeds are used at every point, so curves
are compared on common random numbers, and the output does not depend on the number
of workers.
"""

from __future__ import annotations

import csv
import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from swarmctl.config import Config
from swarmctl.core.events import EventModel
from swarmctl.sim.algorithms import ALGORITHMS, unusable
from swarmctl.sim.runner import RunResult, simulate

FIGURES: dict[int, EventModel] = {
    11: EventModel.STATIC,
    12: EventModel.MOBILE,
    13: EventModel.REGIONAL,
}
ALGORITHMS_PLOTTED = tuple(ALGORITHMS)  # the paper's three, rw-correlated, vf-coverage


@dataclass(frozen=True)
class Sweep:
    name: str  # column value in the CSV
    key: str  # config key it varies
    label: str  # axis label
    values: tuple[float, ...]


SWEEPS = (
    Sweep("uav_count", "uav.count", "number of UAVs", tuple(range(10, 101, 10))),
    Sweep("speed", "uav.speed_m_s", "UAV speed (m/s)", (5, 10, 15, 20, 25)),
    Sweep(
        "event_duration",
        "events.dt_max_s",
        "max event duration dT_max (s)",
        (10, 20, 30, 40, 50, 60),
    ),
)
CSV_COLUMNS = ("figure", "sweep", "x", "algorithm", "edr_mean", "edr_ci95", "seeds")


@dataclass(frozen=True)
class Job:
    figure: int
    sweep: str
    key: str
    x: float
    algorithm: str

    @property
    def cost(self) -> float:
        """Rough relative run time, to start the longest jobs first."""
        return self.x if self.key == "uav.count" else 50.0


@dataclass(frozen=True)
class Point:
    job: Job
    result: RunResult

    def row(self) -> dict[str, object]:
        r = self.result
        return {
            "figure": self.job.figure,
            "sweep": self.job.sweep,
            "x": self.job.x,
            "algorithm": self.job.algorithm,
            "edr_mean": round(r.edr_mean, 6),
            "edr_ci95": round(r.edr_ci95, 6),
            "seeds": len(r.seeds),
        }


def plotted(config: Config) -> list[str]:
    """The curves of a figure: every algorithm the config can run (vf-coverage needs its
    coverage section)."""
    return [a for a in ALGORITHMS_PLOTTED if unusable(config, a) is None]


def plan(figures: Iterable[int], config: Config) -> list[Job]:
    return [
        Job(fig, sweep.name, sweep.key, x, alg)
        for fig in figures
        for sweep in SWEEPS
        for x in sweep.values
        for alg in plotted(config)
    ]


def _run_job(config: Config, job: Job, seeds: Sequence[int]) -> Point:
    cfg = config.with_overrides({job.key: job.x})
    return Point(job, simulate(cfg, job.algorithm, FIGURES[job.figure], seeds).result)


def run_experiment(
    config: Config,
    figures: Sequence[int],
    seeds: Sequence[int],
    workers: int,
    on_done: Callable[[Point], None] | None = None,
) -> list[Point]:
    """All points of ``figures``; ``workers`` processes (1: in this process)."""
    jobs = sorted(plan(figures, config), key=lambda j: -j.cost)
    points: list[Point] = []
    if workers <= 1:
        for job in jobs:
            points.append(_run_job(config, job, seeds))
            if on_done:
                on_done(points[-1])
    else:
        # spawn, not fork: a forked child inherits whatever threads the parent runs
        spawn = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=spawn) as pool:
            futures = [pool.submit(_run_job, config, job, seeds) for job in jobs]
            try:
                for future in as_completed(futures):
                    points.append(future.result())
                    if on_done:
                        on_done(points[-1])
            except BaseException:  # a failed point or Ctrl-C: do not run the rest
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    order = {j: k for k, j in enumerate(plan(figures, config))}
    return sorted(points, key=lambda p: order[p.job])


def write_csv(points: Sequence[Point], path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for p in points:
            writer.writerow(p.row())


def default_workers() -> int:
    return max(1, min(4, os.cpu_count() or 1))
