"""CI cannot skip the real autopilots: with SWARMCTL_REQUIRE_SITL set (``.ci/run`` sets
it), a SITL test whose autopilot is not given fails; without it, it skips and says how
to give it."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.conftest import REPO

TEST = "tests/sitl/test_px4.py::test_takeoff_at_the_first_on_ground"


def run_without_px4(**env: str) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("SWARMCTL_")}
    return subprocess.run(
        [sys.executable, "-m", "pytest", TEST, "-q", "-n", "0", "-p", "no:cacheprovider"],
        capture_output=True, text=True, timeout=120, cwd=REPO, env={**clean, **env},
    )  # fmt: skip


def test_a_missing_autopilot_fails_when_required_and_skips_otherwise():
    required = run_without_px4(SWARMCTL_REQUIRE_SITL="1")
    assert required.returncode == 1, required.stdout[-2000:]
    assert "the real autopilots must fly" in required.stdout
    assert "2 errors" in required.stdout  # both adapters' fleets
    optional = run_without_px4()
    assert optional.returncode == 0, optional.stdout[-2000:]
    assert "2 skipped" in optional.stdout and "SWARMCTL_PX4_SITL" in optional.stdout
