"""Simulator speed: one paper run, a 20-seed batch, the full experiment, step cost vs N.

    python benchmarks/sim_speed.py [--skip-experiment]

Prints markdown tables (BENCHMARKS.md holds the latest copy). All timings are wall
clock after the numba kernels are compiled (a first, untimed call warms them up).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _host import machine

from swarmctl.config import load_config
from swarmctl.core.events import EventModel
from swarmctl.sim.experiment import FIGURES, STUDIES, figure_study
from swarmctl.sim.runner import Simulation, simulate

PACKAGES = ("numpy", "numba")  # versions in the machine line
REPO = Path(__file__).resolve().parents[1]
PAPER = load_config(REPO / "configs" / "paper.yaml")


def timed(fn, repeat: int) -> float:
    fn()  # warm-up: JIT compile, caches
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def paper_runs() -> None:
    one = timed(lambda: simulate(PAPER, "vf", EventModel.STATIC, [0]), 5)
    batch = timed(lambda: simulate(PAPER, "vf", EventModel.STATIC, list(range(20))), 7)
    print("| paper run (50 UAVs, 1000 s, VF, static events) | wall |")
    print("|---|---|")
    print(f"| 1 seed alone | {one:.3f} s |")
    print(f"| 20 seeds as one batch | {batch:.3f} s total, {batch / 20:.4f} s per seed |")
    print()


def experiment() -> None:
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "swarmctl.cli",
                "experiment",
                "--figure",
                "all",
                "--seeds",
                "20",
                "--out",
                out,
                "--config",
                str(REPO / "configs" / "paper.yaml"),
            ],
            check=True,
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        wall = time.perf_counter() - t
    studies = [figure_study(f, PAPER, 20, REPO / STUDIES) for f in sorted(FIGURES)]
    points = sum(len(s.run_keys()) for s in studies) // 20
    print(
        f"`swarmctl experiment --figure all --seeds 20` ({points} points x 20 seeds, default "
        f"workers): **{wall:.1f} s** wall, process start and compile included."
    )
    print()


def rss_bytes() -> int:
    """Resident set size of this process now (Linux /proc; 0 where it is not available)."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    return 0


def peak_rss_bytes() -> int:
    """Peak resident set size of this process so far (ru_maxrss is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def step_cost() -> None:
    """Per-step cost at the paper's density, N = 50 .. 10^6 (one seed each).

    Each N runs past the first transient (40 s; 10 s for 10^6, where a step costs a
    third of a second), then times the VF stepper alone and the whole simulator step.
    The last line gives the memory of the 10^6 run: peak RSS growth over the process
    before it, per drone, with the tracks' share (16 B per drone per recorded period).
    """
    print(
        "| N | field (m) | VF step (neighbours + forces + motion) | agent-steps/s | "
        "ns per agent-step | full simulator step (+ connectivity, tracks) |"
    )
    print("|---|---|---|---|---|---|")
    memory = None
    for n in (50, 1_000, 10_000, 100_000, 1_000_000):
        side = float(1500 * np.sqrt(n / 50))  # the paper's density: 50 UAVs per 1500 m square
        steps = 200 if n <= 1_000 else (50 if n <= 10_000 else (10 if n <= 100_000 else 4))
        warm = 40 if n <= 100_000 else 10
        cfg = PAPER.with_overrides(
            {
                "uav.count": n,
                "field.x_size_m": side,
                "field.y_size_m": side,
                "uav.deploy_square_m": side,
                "sim.duration_s": warm + 2 * steps + 1,
            }
        )
        gc.collect()
        before = rss_bytes()
        peak_before = peak_rss_bytes()
        sim = Simulation(cfg, "vf", [0])
        sim.run(warm)  # past the first transient, kernels compiled
        t = time.perf_counter()
        for k in range(steps):  # the algorithm alone, on its own clock
            sim.stepper.step(sim.swarm, sim.t + k * sim.dt)
        algo = (time.perf_counter() - t) / steps
        samples = sim.k + 1
        if n == 1_000_000:  # the process never held this much before: the peak is this run's
            memory = (max(peak_rss_bytes(), peak_before) - before, samples)
        del sim
        gc.collect()
        sim = Simulation(cfg, "vf", [0])
        sim.run(warm)
        t = time.perf_counter()
        sim.run(sim.t + steps)
        full = (time.perf_counter() - t) / steps
        del sim
        print(
            f"| {n:,} | {side:,.0f} | {algo * 1e3:.3f} ms | {n / algo / 1e6:.2f} M | "
            f"{algo / n * 1e9:.0f} | {full * 1e3:.3f} ms ({n / full / 1e6:.2f} M/s) |",
            flush=True,
        )
    print()
    if memory is not None:
        grown, samples = memory
        n = 1_000_000
        print(
            f"10^6 drones: peak RSS growth {grown / 2**20:,.0f} MiB = {grown / n:,.0f} B per "
            f"drone, of which tracks {16 * samples} B ({samples} recorded periods x 16 B); "
            f"state and step temporaries {grown / n - 16 * samples:,.0f} B per drone."
        )
        print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-experiment", action="store_true")
    args = ap.parse_args()
    print(f"Machine: {machine(PACKAGES)} (kernels are single-threaded)")
    print()
    paper_runs()
    if not args.skip_experiment:
        experiment()
    step_cost()


if __name__ == "__main__":
    main()
