"""Keys for tests: the ground station's command key pair (drones hold its public half)."""

from __future__ import annotations

from swarmctl.gossip.security import CommandKey

GCS = CommandKey.generate()  # a ground station's: it signs commands
DRONES = GCS.verifying()  # what every drone holds: it verifies them
