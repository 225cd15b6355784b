"""Studies: the paper's figure set locally and on a 2-worker Dask LocalCluster, and what a
task costs beyond its simulation on each runner.

    python benchmarks/sweep.py

Prints markdown tables (BENCHMARKS.md holds the latest copy). Wall times include process
start and loading the compiled kernels from numba's cache (warm: run once before).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from swarmctl.sim.study import load_study
from swarmctl.sim.sweep import open_runner, run_study

REPO = Path(__file__).resolve().parents[1]


def figure_set(out: Path, *extra: str) -> float:
    command = [sys.executable, "-m", "swarmctl.cli", "experiment", "--figure", "all"]
    t = time.perf_counter()
    subprocess.run(
        [*command, "--seeds", "20", "--out", str(out), *extra],
        check=True,
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - t


def same_files(a: Path, b: Path) -> bool:
    """Every CSV under ``a`` has the same bytes under ``b``."""
    names = sorted(p.relative_to(a) for p in a.rglob("*.csv"))
    return bool(names) and all((a / n).read_bytes() == (b / n).read_bytes() for n in names)


def task_overhead(tasks: int = 200) -> None:
    """``tasks`` tasks of almost no work (5 drones, 5 s, one seed each): the wall time per
    task on each runner, minus the simulation itself, is what a task costs to ship."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "tiny.yaml"
        path.write_text(
            yaml.safe_dump(
                {
                    "base": str(REPO / "configs" / "paper.yaml"),
                    "algorithms": ["vf"],
                    "set": {"sim.duration_s": 5, "events.count": 10},
                    "seeds": tasks,
                    "batch": 1,
                    "sweeps": [{"name": "n", "vary": {"uav.count": [5]}}],
                }
            )
        )
        study = load_study(path)
        rows = []
        for name, cluster, workers in [
            ("in process", None, 1),
            ("2 processes", None, 2),
            ("Dask LocalCluster, 2 workers", "local:2", 1),
        ]:
            with open_runner(cluster, workers) as run:
                run_study(study, Path(tmp) / "warm", run, fresh=True)  # start, compile, load
                t = time.perf_counter()
                run_study(study, Path(tmp) / name, run)
                rows.append((name, (time.perf_counter() - t) / tasks))
        compute = rows[0][1]
        print(
            "| runner (tasks of 5 drones x 5 s, 1 seed) | wall per task | beyond the simulation |"
        )
        print("|---|---|---|")
        for name, per_task in rows:
            parallel = 1 if name == "in process" else 2
            print(
                f"| {name} | {per_task * 1e3:.2f} ms | "
                f"{(per_task * parallel - compute) * 1e3:.2f} ms per task per worker |"
            )
        print()


def main() -> None:
    subprocess.run(
        [sys.executable, "-m", "swarmctl.cli", "--help"], check=True, stdout=subprocess.DEVNULL
    )
    with tempfile.TemporaryDirectory() as tmp:
        local = figure_set(Path(tmp) / "local")
        dask = figure_set(Path(tmp) / "dask", "--cluster", "local:2")
        same = same_files(Path(tmp) / "local", Path(tmp) / "dask")
        paper = same_files(REPO / "docs" / "paper", Path(tmp) / "dask")
    print("| `swarmctl experiment --figure all --seeds 20` (315 points x 20 seeds) | wall |")
    print("|---|---|")
    print(f"| local processes (default workers: 2 on this machine) | {local:.1f} s |")
    print(f"| `--cluster local:2` (Dask LocalCluster, 2 workers, loopback) | {dask:.1f} s |")
    print()
    print(f"Every CSV byte for byte the same on both: {same}; the figures' tables the same as")
    print(f"docs/paper/fig1*.csv: {paper}.")
    print()
    task_overhead()


if __name__ == "__main__":
    main()
