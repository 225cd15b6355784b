"""sitl_mock: a kinematic MAVLink vehicle fleet (ArduCopter-like and PX4-like).

Stands in for real autopilots in CI, demos and laptops; independent MAVLink clients
(pymavlink, MAVSDK) drive it as they drive ArduPilot or PX4. It never imports swarmctl.
"""

from sitl_mock.fleet import FleetConfig, FleetSim, Layout
from sitl_mock.modes import CopterMode, Personality, Px4MainMode, Px4SubMode

__all__ = ["CopterMode", "FleetConfig", "FleetSim", "Layout", "Personality", "Px4MainMode",
           "Px4SubMode"]
