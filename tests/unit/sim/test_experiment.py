"""Sweeps write the promised CSV and figures; results do not depend on the worker count."""

from __future__ import annotations

import csv

import msgspec
import pytest

from swarmctl.sim import experiment
from swarmctl.sim.experiment import CSV_COLUMNS, Sweep, plan, plotted, run_experiment, write_csv


@pytest.fixture
def small_sweeps(monkeypatch):
    monkeypatch.setattr(
        experiment,
        "SWEEPS",
        (
            Sweep("uav_count", "uav.count", "number of UAVs", (10, 30)),
            Sweep("speed", "uav.speed_m_s", "UAV speed (m/s)", (5, 25)),
            Sweep("event_duration", "events.dt_max_s", "dT_max (s)", (10, 60)),
        ),
    )


def test_experiment_csv_and_worker_independence(paper, small_sweeps, tmp_path):
    cfg = paper.with_overrides({"sim.duration_s": 150})
    one = run_experiment(cfg, [12], [0, 1], workers=1)
    two = run_experiment(cfg, [12], [0, 1], workers=2)
    assert [p.row() for p in one] == [p.row() for p in two]
    assert len(one) == 3 * 2 * 5
    path = tmp_path / "fig12.csv"
    write_csv(one, path)
    rows = list(csv.DictReader(path.open()))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 30
    assert {r["algorithm"] for r in rows} == {"vf", "vf-coverage", "virfid", "rw", "rw-correlated"}
    assert all(r["figure"] == "12" and r["seeds"] == "2" for r in rows)
    by = {(r["sweep"], float(r["x"]), r["algorithm"]): float(r["edr_mean"]) for r in rows}
    # more drones see more: the paper's first trend, on its own 2-seed scale
    assert by["uav_count", 30, "vf"] > by["uav_count", 10, "vf"]


def test_figures_plot_coverage_mode_only_where_the_config_has_it(paper, live):
    assert plotted(paper) == ["vf", "vf-coverage", "virfid", "rw", "rw-correlated"]
    bare = msgspec.structs.replace(live, coverage=None)
    assert "vf-coverage" not in plotted(bare)
    assert {j.algorithm for j in plan([11], bare)} == set(plotted(bare))
