"""Shared fixtures: the paper and live configurations, loaded once."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings

from swarmctl.config import Config, load_config

# The first call of a numba kernel compiles it (seconds on a cold cache): never a deadline.
settings.register_profile("swarmctl", deadline=None)
settings.load_profile("swarmctl")

REPO = Path(__file__).resolve().parents[1]
PAPER_YAML = REPO / "configs" / "paper.yaml"
LIVE_YAML = REPO / "configs" / "live.yaml"


@pytest.fixture(scope="session")
def paper() -> Config:
    return load_config(PAPER_YAML)


@pytest.fixture(scope="session")
def live() -> Config:
    return load_config(LIVE_YAML)


@pytest.fixture(scope="session")
def live_coverage(live) -> Config:
    """live.yaml flying coverage mode, on the field the demo sizes for 20 drones."""
    from swarmctl.demo.plan import coverage_config

    return coverage_config(live, 20)


# The modules that fly fleets in real time (real autopilots, the demo, ten or more agents,
# SITL's fixed ports): on 2 cores two of them at once starve each other's control loops,
# so they share one xdist group and fly one after another on one worker, while the other
# worker runs everything else. Every module is a group of its own otherwise: its tests
# stay together, in order, with their module fixtures (pyproject: --dist loadgroup).
FLIGHTS = frozenset({
    "tests/sitl/test_px4.py", "tests/sitl/test_arducopter.py", "tests/e2e/test_demo.py",
    "tests/integration/test_agents.py", "tests/integration/test_partitions.py",
    "tests/integration/test_router_mesh.py", "tests/integration/test_launch_processes.py",
    "tests/integration/test_agent_process.py",
})  # fmt: skip


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        module = item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group("flights" if module in FLIGHTS else module))
