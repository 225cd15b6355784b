"""The one-command demo, smaller: 12 drones, short dwells. Every phase must succeed, and
``swarmctl analyze`` must compute from the recording the EDR the demo reported."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from swarmctl.config import load_config
from swarmctl.demo.plan import coverage_config
from swarmctl.gcs.web.browser import find_chromium

pytestmark = pytest.mark.timeout(600)
REPO = Path(__file__).resolve().parents[2]


def swarmctl(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "swarmctl.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=REPO,
    )


def test_the_demo_flies_every_phase_and_analyze_agrees(tmp_path):
    """... with the live map served (--web) and its picture taken after the split."""
    out = tmp_path / "demo"
    result = swarmctl(
        "demo", "--drones", "12", "--duration", "3", "--out", str(out), "--json",
        "--web", "--listen", "127.0.0.1:0", timeout=540,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-6000:]
    assert "map: http://127.0.0.1:" in result.stderr
    report = json.loads(result.stdout)
    assert set(report) >= {"phases", "edr", "delivered_edr", "drones", "out"}
    names = [p["name"] for p in report["phases"]]
    assert names == ["takeoff", "form", "relocate", "split", "merge", "rtl+land"], names
    assert all(p["ok"] for p in report["phases"]), report["phases"]
    assert report["drones"] == 12 and report["out"] == str(out)
    assert 0.0 < report["edr"] <= 1.0 and report["delivered_edr"] <= report["edr"]
    for name in ("recording", "events", "plot"):
        assert Path(report["files"][name]).stat().st_size > 0
    if find_chromium() is None and not os.environ.get("SWARMCTL_REQUIRE_BROWSER"):
        assert "no map picture: no Chromium found" in result.stderr
    else:
        picture = Path(report["files"]["map"])
        assert picture == out / "map.png"
        assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and picture.stat().st_size > 20_000
    again = swarmctl(
        "analyze",
        report["files"]["recording"],
        "--events",
        report["files"]["events"],
        "--json",
        timeout=120,
    )
    assert again.returncode == 0, again.stderr
    analysis = json.loads(again.stdout)
    assert analysis["edr"] == report["edr"]
    assert analysis["delivered_edr"] == report["delivered_edr"]


def test_the_coverage_demo_flies_what_the_simulator_computes(tmp_path):
    """Sim-to-live (SPEC 11): 25 agents (the default: a full 5 x 5 block) fly coverage
    mode on sitl_mock for 150 s on the field the demo sizes for them; ``swarmctl analyze``
    of the recording and ``swarmctl simulate`` on the same config, seed and duration agree
    on the EDR within 0.05, and what the network delivered is within 0.02 of what it saw."""
    out = tmp_path / "coverage"
    result = swarmctl(
        "demo", "--coverage", "--duration", "150", "--out", str(out), "--json", timeout=540
    )
    assert result.returncode == 0, result.stderr[-6000:]
    report = json.loads(result.stdout)
    names = [p["name"] for p in report["phases"]]
    assert names == ["takeoff", "form", "monitor", "rtl+land"], names
    assert all(p["ok"] for p in report["phases"]), report["phases"]
    analyzed = swarmctl(
        "analyze", report["files"]["recording"], "--events-model", "static", "--seed", "0",
        "--json", timeout=120,
    )  # fmt: skip
    assert analyzed.returncode == 0, analyzed.stderr
    live = json.loads(analyzed.stdout)
    assert (live["edr"], live["delivered_edr"]) == (report["edr"], report["delivered_edr"])
    assert 145 <= live["duration_s"] <= report["sim_duration_s"] <= 151
    assert live["drones"] == 25
    flown = coverage_config(load_config(REPO / "configs" / "live.yaml"), 25)
    assert flown.field.x_size_m == 285.0  # 5 x 5 sites at 57 m
    sets = {
        "uav.count": 25, "agent.formation": "coverage", "field.x_size_m": flown.field.x_size_m,
        "field.y_size_m": flown.field.y_size_m, "uav.deploy_square_m": flown.uav.deploy_square_m,
        "sim.duration_s": report["sim_duration_s"],
    }  # fmt: skip
    overrides = [a for k, v in sets.items() for a in ("--set", f"{k}={v!r}")]  # exact floats
    simulated = swarmctl(
        "simulate", "--config", "configs/live.yaml", "--algorithm", "vf-coverage", "--seeds", "1",
        *overrides, "--json", timeout=120,
    )  # fmt: skip
    assert simulated.returncode == 0, simulated.stderr
    sim = json.loads(simulated.stdout)
    assert sim["edr"][0] == pytest.approx(report["sim_edr"], abs=1e-12)
    assert sim["connected_fraction"] >= 0.99
    assert abs(live["edr"] - sim["edr"][0]) <= 0.05, (live, sim)
    assert live["edr"] - live["delivered_edr"] <= 0.02, live
    assert live["edr"] >= 0.9  # and it covers its field
