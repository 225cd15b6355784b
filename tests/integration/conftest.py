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
from swarmctl.vehicle.settings import LinkSettings

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)  # vehicle 0's home is the fleet origin


# The link tests judge the link (frames, clamps, timing), so their PX4 flies a stiff,
# dragless airframe that tracks a velocity within a second; the real PX4's slow velocity
# loop is pinned by tests/sitl_mock/test_mock_realism.py and tests/sitl.
STIFF_PX4 = {"SIH_KDV": 0.0, "MPC_XY_VEL_P_ACC": 4.0, "MPC_XY_VEL_I_ACC": 0.0}


@contextmanager
def fleet(
    personality: Personality,
    count: int = 1,
    spacing_m: float = 5.0,
    ekf_settle_s: float = 0.0,
    realistic_px4: bool = False,
) -> Iterator[FleetThread]:
    """A mock fleet; position estimate usable at once unless ``ekf_settle_s`` says
    otherwise; PX4 stiff unless ``realistic_px4``."""
    config = FleetConfig(
        count, personality, tuple(ORIGIN), spacing_m=spacing_m, ekf_settle_s=ekf_settle_s
    )
    thread = FleetThread(MockServer(config, base_port=0))
    thread.start()
    try:
        if personality is Personality.PX4 and not realistic_px4:
            for i in range(count):
                for name, value in STIFF_PX4.items():
                    thread.call(thread.server.faults.set_param, i, name, value)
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
