"""Shared fixtures: the paper and live configurations, loaded once."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

from swarmctl.config import Config, load_config

# The first call of a numba kernel compiles it (seconds on a cold cache): never a deadline.
settings.register_profile("swarmctl", deadline=None)
settings.load_profile("swarmctl")

# Agents record their custody of a drone under $XDG_STATE_HOME/swarmctl: in tests, a
# folder of this session's (each xdist worker its own), never the user's, gone at exit.
os.environ["XDG_STATE_HOME"] = _STATE = tempfile.mkdtemp(prefix="swarmctl-test-state-")
atexit.register(shutil.rmtree, _STATE, ignore_errors=True)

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


# On two xdist workers (pyproject: -n 2 --dist loadgroup), the modules that fly fleets in
# real time (real autopilots, the demo and the map, ten or more agents, SITL's fixed
# ports) form one "serial" group: one worker flies them one after another, since on 2
# cores a flight beside another loses its setpoint stream (12 PX4 failsafes at once in a
# demo, seen). Those that take a whole core for long stretches (the unit tests' numba
# kernels, Dask, process pools) join that group when flights run: the other worker then
# runs only what takes a small share of a core (one mock vehicle, a few Zenoh sessions).
# Every other module is a group of its own, its tests together and in order.
FLIGHTS = frozenset({
    "tests/sitl/test_px4.py", "tests/sitl/test_arducopter.py",
    "tests/integration/test_agents.py", "tests/integration/test_partitions.py",
    "tests/integration/test_router_mesh.py", "tests/integration/test_launch_processes.py",
    "tests/integration/test_agent_process.py",
})  # fmt: skip
CORE_HEAVY = frozenset({
    "tests/integration/test_sweep_workers.py", "tests/sitl_mock/test_mock_cli.py",
})  # fmt: skip


def _flies(module: str) -> bool:
    return module in FLIGHTS or module.startswith("tests/e2e/")


def _core_heavy(module: str) -> bool:
    return module in CORE_HEAVY or module.startswith("tests/unit/")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    modules = [item.nodeid.split("::")[0] for item in items]
    flights = any(_flies(m) for m in modules)
    for item, module in zip(items, modules, strict=True):
        serial = _flies(module) or (flights and _core_heavy(module))
        item.add_marker(pytest.mark.xdist_group("serial" if serial else module))
