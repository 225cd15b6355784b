"""The one-command demo, smaller: 12 drones, short dwells. Every phase must succeed, and
``swarmctl analyze`` must compute from the recording the EDR the demo reported."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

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
    out = tmp_path / "demo"
    result = swarmctl(
        "demo", "--drones", "12", "--duration", "3", "--out", str(out), "--json", timeout=540
    )
    assert result.returncode == 0, result.stderr[-6000:]
    report = json.loads(result.stdout)
    assert set(report) >= {"phases", "edr", "delivered_edr", "drones", "out"}
    names = [p["name"] for p in report["phases"]]
    assert names == ["takeoff", "form", "relocate", "split", "merge", "rtl+land"], names
    assert all(p["ok"] for p in report["phases"]), report["phases"]
    assert report["drones"] == 12 and report["out"] == str(out)
    assert 0.0 < report["edr"] <= 1.0 and report["delivered_edr"] <= report["edr"]
    for name in ("recording", "events", "plot"):
        assert Path(report["files"][name]).stat().st_size > 0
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
