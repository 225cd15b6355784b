"""A study's tasks on real workers: the same bytes in-process, on a process pool and on a
Dask LocalCluster (loopback); Ctrl-C on ``swarmctl sweep`` keeps what finished and
``--resume`` finishes the same study."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time

from distributed import LocalCluster

from swarmctl.core.events import EventModel
from swarmctl.sim.runner import simulate
from swarmctl.sim.study import load_study
from swarmctl.sim.sweep import RUNS, open_runner, run_study
from tests.unit.sim.test_sweep import _files, write_study


def test_the_same_bytes_in_process_on_a_pool_and_on_a_dask_local_cluster(tmp_path):
    study = load_study(write_study(tmp_path))
    outputs = []
    for name, cluster, workers in [("here", None, 1), ("pool", None, 2), ("dask", "local:2", 1)]:
        with open_runner(cluster, workers) as run:
            run_study(study, tmp_path / name, run)
        outputs.append(_files(tmp_path / name))
    # a scheduler that runs elsewhere, reached by its address (here: on loopback)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as cluster, open_runner(cluster.scheduler_address, 1) as run:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        run_study(study, tmp_path / "address", run)
    outputs.append(_files(tmp_path / "address"))
    rebatched = load_study(write_study(tmp_path, name="rebatched", batch=3))
    with open_runner(None, 1) as run:
        run_study(rebatched, tmp_path / "rebatched", run)
    outputs.append(_files(tmp_path / "rebatched"))
    assert all(o == outputs[0] for o in outputs[1:])
    rows = list(csv.DictReader((tmp_path / "dask" / RUNS).open()))
    assert len(rows) == 60 and rows[0]["sweep"] == "count" and rows[0]["seed"] == "0"
    # a row is the simulator's own number for that point, algorithm, model and seed
    point = study.sweeps[1].points[1]
    row = next(
        r
        for r in rows
        if (r["sweep"], r["point"], r["algorithm"], r["events"], r["seed"])
        == ("both", "1", "vf", "mobile", "2")
    )
    alone = simulate(point.config, "vf", EventModel.MOBILE, [2]).result
    assert float(row["edr"]) == alone.edr[0]
    assert float(row["connected_fraction"]) == alone.connected_fraction[0]
    assert row["uav.speed_m_s"] == "10.5" and row["uav.count"] == ""


def test_ctrl_c_keeps_the_finished_runs_and_resume_finishes_the_same_study(tmp_path):
    # 500 runs of a task each: far more than the few it takes to see runs kept, so the
    # signal lands mid-study even when this test process is slow to look
    study = write_study(tmp_path, seeds=100, batch=1, algorithms=["vf"], events=["static"])
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    command = [sys.executable, "-m", "swarmctl.cli", "sweep", str(study), "--workers", "2"]
    subprocess.run([*command, "--out", str(whole)], check=True, capture_output=True, timeout=120)
    proc = subprocess.Popen(
        [*command, "--out", str(cut)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's Ctrl-C reaches it
        # and started with SIGINT ignored, as a script's background job is: still stops
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            runs = cut / RUNS
            if runs.exists() and len(runs.read_text().splitlines()) > 3:
                break
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    assert proc.returncode == 2, err
    assert "interrupted: " in err and "--resume runs the rest" in err
    kept = len((cut / RUNS).read_text().splitlines()) - 1
    assert 3 <= kept < 500
    subprocess.run([*command, "--out", str(cut), "--resume"], check=True, capture_output=True,
                   timeout=120)  # fmt: skip
    assert _files(cut) == _files(whole)
