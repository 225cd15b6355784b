"""Coverage mode against the paper's algorithms (issue 13): EDR, connectivity, formation.

At the paper's setup (configs/paper.yaml: 50 UAVs deployed in the 500 m square, 1000 s,
formation time counted), on seeds 0..N-1: the EDR of every algorithm for static, mobile
and regional events (mean and 95% t-interval), the fraction of periods in which every
network is connected (on drone positions), the paired difference vf-coverage minus
rw-correlated with its 95% interval, and for the formations the time until 95% of the
field lies within R_s of some drone's orbit (of a disc of R_s + R_circle round a centre;
VirFID: of R_s round a drone). Prints markdown (BENCHMARKS.md and docs/paper.md hold a copy).

    python benchmarks/coverage.py [--seeds 20] [--config configs/paper.yaml]
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np
from scipy import stats
from scipy.spatial import cKDTree

from swarmctl.config import Config, load_config
from swarmctl.core.events import EventModel
from swarmctl.sim.algorithms import ALGORITHMS, unusable
from swarmctl.sim.runner import RunResult, Simulation, ci95_halfwidth, simulate

MODELS = (EventModel.STATIC, EventModel.MOBILE, EventModel.REGIONAL)
VARIANTS = {  # --variants: how the coverage constants were chosen (docs/tuning.md)
    "chosen (paper.yaml)": {},
    "orbit 50 m": {"coverage.orbit_radius_m": 50},
    "orbit 75 m": {"coverage.orbit_radius_m": 75},
    "margin 2% (196 m)": {"coverage.link_margin": 0.02},
    "margin 5% (190 m)": {"coverage.link_margin": 0.05},
    "no compact hold": {"coverage.spread_hold_s": 0},
    "hold 20 s": {"coverage.spread_hold_s": 20},
    "opening 2.5 m/s": {"coverage.spread_rate_m_s": 2.5},
    "open at once (no net)": {"coverage.spread_rate_m_s": 0},
}
GRID_M = 10.0  # field sampled on this grid for the covered fraction


def paired(a: list[float], b: list[float]) -> tuple[float, float]:
    """Mean of a - b seed by seed and the half-width of its 95% t-interval."""
    d = np.subtract(a, b)
    return float(d.mean()), ci95_halfwidth(d.tolist())


def time_to_cover(config: Config, algorithm: str, seeds: range, share: float = 0.95) -> list:
    """Per seed: the first time (s) at which ``share`` of the field lies within R_s of
    some drone's orbit; NaN if never within the run."""
    sim = Simulation(config, algorithm, seeds)
    params = config.vf_params(coverage=algorithm == "vf-coverage")
    reach = config.uav.sensing_range_m
    on_centres = algorithm in ("vf", "vf-coverage")
    if on_centres:
        reach += params.r_circle
    xs = np.arange(GRID_M / 2, config.field.x_size_m, GRID_M)
    ys = np.arange(GRID_M / 2, config.field.y_size_m, GRID_M)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    found = [math.nan] * len(seeds)
    while sim.k < sim.n_steps and any(math.isnan(f) for f in found):
        sim.step()
        points = sim.swarm.centre if on_centres else sim.swarm.pos
        for w in range(len(seeds)):
            if not math.isnan(found[w]):
                continue
            d, _ = cKDTree(points[sim.swarm.rows_of(w)]).query(grid, distance_upper_bound=reach)
            if np.isfinite(d).mean() >= share:
                found[w] = sim.t
    return found


def variants(config: Config, seeds: range) -> None:
    print("| coverage variant | static | mobile | connected_fraction |")
    print("|---|---|---|---|")
    for name, overrides in VARIANTS.items():
        cfg = config.with_overrides(overrides)
        static = simulate(cfg, "vf-coverage", EventModel.STATIC, seeds).result
        mobile = simulate(cfg, "vf-coverage", EventModel.MOBILE, seeds).result
        print(f"| {name} | {static.edr_mean:.3f} ± {static.edr_ci95:.3f} | "
              f"{mobile.edr_mean:.3f} ± {mobile.edr_ci95:.3f} | "
              f"{np.mean(static.connected_fraction):.4f} |")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/paper.yaml")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--variants", action="store_true", help="the coverage constants' sweep")
    args = ap.parse_args()
    config = load_config(args.config)
    seeds = range(config.seed, config.seed + args.seeds)
    if args.variants:
        variants(config, seeds)
        return
    algorithms = [a for a in ALGORITHMS if unusable(config, a) is None]
    started = time.perf_counter()
    results: dict[tuple[str, EventModel], RunResult] = {}
    for algorithm in algorithms:
        for model in MODELS:
            results[algorithm, model] = simulate(config, algorithm, model, seeds).result
    machine = platform.processor() or platform.machine()
    last = seeds.stop - 1
    print(f"Machine: {machine}, Python {platform.python_version()}; {args.config}, "
          f"seeds {seeds.start}..{last}\n")  # fmt: skip
    print("| algorithm | static | mobile | regional | connected_fraction |")
    print("|---|---|---|---|---|")
    for algorithm in algorithms:
        cells = [
            f"{results[algorithm, m].edr_mean:.3f} ± {results[algorithm, m].edr_ci95:.3f}"
            for m in MODELS
        ]
        connected = np.mean(results[algorithm, EventModel.STATIC].connected_fraction)
        print(f"| {algorithm} | {' | '.join(cells)} | {connected:.4f} |")
    print("\nPaired by seed (95% t-interval of the mean difference):\n")
    print("| difference | static | mobile | regional |")
    print("|---|---|---|---|")
    for other in ("rw-correlated", "vf", "virfid"):
        if other not in algorithms or "vf-coverage" not in algorithms:
            continue
        cells = []
        for m in MODELS:
            mean, half = paired(results["vf-coverage", m].edr, results[other, m].edr)
            cells.append(f"{mean:+.3f} ± {half:.3f}")
        print(f"| vf-coverage - {other} | {' | '.join(cells)} |")
    print("\nTime until 95% of the field lies within R_s of some drone's orbit:\n")
    print("| algorithm | mean (s) | min - max (s) | seeds that got there |")
    print("|---|---|---|---|")
    for algorithm in [a for a in ("vf-coverage", "vf", "virfid") if a in algorithms]:
        times = np.array(time_to_cover(config, algorithm, seeds))
        got = np.isfinite(times)
        if got.any():
            t = times[got]
            row = f"{t.mean():.0f} | {t.min():.0f} - {t.max():.0f}"
        else:
            row = "never | -"
        print(f"| {algorithm} | {row} | {got.sum()} of {len(times)} |")
    fastest, slowest = stats.describe([r.wall_s for r in results.values()]).minmax
    print(f"\n{len(results)} runs in {time.perf_counter() - started:.0f} s "
          f"(one run of {args.seeds} seeds: {fastest:.1f}-{slowest:.1f} s)")  # fmt: skip


if __name__ == "__main__":
    main()
