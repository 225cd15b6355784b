"""What the demo flies: its defaults, and coverage mode's field sized for the fleet."""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarmctl.config import Config, ConfigError
from swarmctl.demo.local_fleet import LocalFleet, grid_extent

DRONES, COVERAGE_DRONES = 20, 25  # a full 5 x 5 block
DWELL_S, COVERAGE_WINDOW_S = 20.0, 180.0


@dataclass(frozen=True)
class Plan:
    """What the demo flies: the config (coverage mode's sized for the fleet), the fleet,
    and how long (each formation held; coverage mode: the monitoring recorded)."""

    config: Config
    drones: int
    duration_s: float


def plan(config: Config, drones: int | None, duration_s: float | None, coverage: bool) -> Plan:
    """The demo's defaults filled in and checked (ValueError, one line)."""
    drones = drones if drones is not None else COVERAGE_DRONES if coverage else DRONES
    if duration_s is None:
        duration_s = COVERAGE_WINDOW_S if coverage else DWELL_S
    if coverage:
        if duration_s < 10 * config.sim.dt_s:
            least = 10 * config.sim.dt_s
            raise ValueError(
                f"--duration {duration_s:g}: must be at least {least:g} s with --coverage "
                "(10 periods)"
            )
        try:
            config = coverage_config(config, drones)
        except (ConfigError, ValueError) as err:
            raise ValueError(f"--coverage: {err}") from None
    elif config.agent.formation == "coverage":
        raise ValueError("agent.formation: coverage: fly it with swarmctl demo --coverage")
    return Plan(config, drones, duration_s)


def coverage_config(config: Config, drones: int) -> Config:
    """The demo's coverage mode: ``agent.formation: coverage`` on a square field sized for
    the fleet, the smallest odd number of lattice sites per side that seats every drone
    (the block centres on its root in the middle), and the simulator's deployment square
    as wide as the mock fleet's grid of homes (centred on the field's centre)."""
    if config.coverage is None:
        raise ValueError("the config has no coverage section")
    rho = config.coverage_link_spacing()
    side = math.ceil(math.sqrt(drones))
    side += 1 - side % 2
    field = side * rho
    grid = max(grid_extent(drones, LocalFleet.spacing_m))
    return config.with_overrides({
        "agent.formation": "coverage", "uav.count": drones, "field.x_size_m": field,
        "field.y_size_m": field, "uav.deploy_square_m": min(grid, field),
    })  # fmt: skip


