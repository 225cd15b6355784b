"""The fleet's key files: written once by ``swarmctl keys init DIR``, replaced whole.

Three files: ``fleet.key`` (the HMAC key every drone and ground station holds, hex),
``gcs.key`` (the ground station's Ed25519 private key, ground stations only) and
``gcs.pub`` (its public key, every drone). Secrets are written mode 600, the public key
644; every write goes to a temporary file first and is renamed over, so that a crash
never leaves a torn key behind.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from swarmctl.gossip.security import CommandKey, FleetKey

FLEET_KEY, COMMAND_SECRET, COMMAND_KEY = "fleet.key", "gcs.key", "gcs.pub"


@dataclass(frozen=True)
class KeyFiles:
    fleet: Path
    secret: Path
    public: Path

    @classmethod
    def in_dir(cls, folder: str | Path) -> KeyFiles:
        folder = Path(folder)
        return cls(folder / FLEET_KEY, folder / COMMAND_SECRET, folder / COMMAND_KEY)


def write_file(path: Path, text: str, mode: int) -> None:
    """``text`` at ``path`` whole or not at all, with ``mode`` from its first byte."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(text + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_command_key(files: KeyFiles, key: CommandKey) -> None:
    """The ground station's pair (its private half only if ``key`` has one)."""
    if key.private is not None:
        write_file(files.secret, key.private_text(), 0o600)
    write_file(files.public, key.public_text(), 0o644)


def init_keys(folder: str | Path) -> KeyFiles:
    """A new fleet key and ground-station key pair in ``folder``; ValueError (one line) if
    any of the three files is there already: nothing is overwritten, nothing half-made."""
    folder = Path(folder)
    files = KeyFiles.in_dir(folder)
    there = [p.name for p in (files.fleet, files.secret, files.public) if p.exists()]
    if there:
        raise ValueError(f"{folder}: {', '.join(there)} already there; not overwriting")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{folder}: cannot create it ({err.strerror})") from None
    write_file(files.fleet, FleetKey.generate().secret.hex(), 0o600)
    write_command_key(files, CommandKey.generate())
    return files
