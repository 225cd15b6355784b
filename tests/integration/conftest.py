"""Fixtures for vehicle-link tests against a real sitl_mock fleet on loopback.

The fleet runs in its own thread and event loop (as a separate autopilot would), binds
ephemeral 127.0.0.1 ports, and is always stopped, also when a test fails.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest

from sitl_mock.fleet import FleetConfig
from sitl_mock.modes import Personality
from sitl_mock.server import FleetThread, MockServer
from swarmctl.geo import GeoOrigin
from swarmctl.vehicle.types import LinkSettings

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)  # vehicle 0's home is the fleet origin


@contextmanager
def fleet(
    personality: Personality, count: int = 1, spacing_m: float = 5.0
) -> Iterator[FleetThread]:
    config = FleetConfig(count, personality, tuple(ORIGIN), spacing_m=spacing_m)
    thread = FleetThread(MockServer(config, base_port=0))
    thread.start()
    try:
        yield thread
    finally:
        thread.stop()


@pytest.fixture
def mock_fleet() -> Callable[..., object]:
    """``with mock_fleet(Personality.PX4, count=1) as f: f.ports[0] ...``"""
    return fleet


@pytest.fixture
def settings() -> LinkSettings:
    return LinkSettings(origin=ORIGIN, command_timeout_s=5.0, heartbeat_timeout_s=3.0)
