"""Keys for tests: the ground station's command key pair (drones hold its public half),
and a fleet's key files written as ``swarmctl keys init`` writes them."""

from __future__ import annotations

from pathlib import Path

from swarmctl.agent.settings import FleetSettings
from swarmctl.gossip.keyfiles import init_keys
from swarmctl.gossip.security import CommandKey

GCS = CommandKey.generate()  # a ground station's: it signs commands
DRONES = GCS.verifying()  # what every drone holds: it verifies them


def write_keys(folder: Path) -> dict[str, str]:
    """A fleet's three key files in ``folder``, as config overrides (dotted keys)."""
    files = init_keys(folder)
    return {
        "fleet.key_file": str(files.fleet),
        "fleet.command_key_file": str(files.public),
        "fleet.command_secret_file": str(files.secret),
    }


def key_args(fleet: FleetSettings) -> list[str]:
    """``--set`` arguments pointing a swarmctl command at ``fleet``'s key files."""
    return [
        "--set", f"fleet.key_file={fleet.key_file}",
        "--set", f"fleet.command_key_file={fleet.command_key_file}",
        "--set", f"fleet.command_secret_file={fleet.command_secret_file}",
    ]  # fmt: skip
