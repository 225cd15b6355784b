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
