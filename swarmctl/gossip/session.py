"""Opening a node's Zenoh session, and the fleet key it signs with: what an agent, a
ground station and a recorder share before they can hear the fleet.

Every problem the operator can fix (a bad endpoint, no router, a missing key) comes out
as one ``SessionError`` line.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

from swarmctl.gossip.router import RECONNECT
from swarmctl.gossip.security import CommandKey, FleetKey
from swarmctl.gossip.zenoh_transport import ZenohTransport, zenoh_config

if TYPE_CHECKING:
    from swarmctl.agent.settings import FleetSettings
    from swarmctl.config import Config

OPEN_TIMEOUT_S = 15.0


class SessionError(Exception):
    """Something the operator must fix before a node can join the fleet (one line)."""


@dataclass(frozen=True)
class ZenohOptions:
    """How a node's session reaches the others (see docs/zenoh.md)."""

    file: str | None = None  # a configs/zenoh/*.json5
    mode: str | None = None  # peer / client; None: the file's (peer if no file)
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()

    def loopback_only(self) -> bool:
        """Every endpoint named is on loopback and nothing else may be reached (no file:
        a file's endpoints and scouting are not judged here)."""
        if self.file or not (self.listen or self.mode == "client"):
            return False  # a peer with no listen endpoint listens on every interface
        hosts = [e.partition("/")[2].split("#")[0].rpartition(":")[0].strip("[]")
                 for e in (*self.connect, *self.listen)]  # fmt: skip
        return bool(hosts) and all(h in ("127.0.0.1", "::1", "localhost") for h in hosts)

    def fixed_listen(self) -> list[str]:
        """The listen endpoints with a fixed port (one session only can bind each), from
        ``listen`` and the file; a bad file is left to ``open`` to report."""
        endpoints: object = list(self.listen)
        if self.file and not self.listen:
            with contextlib.suppress(Exception):
                endpoints = json.loads(zenoh_config(self.file).get_json("listen/endpoints"))
        if isinstance(endpoints, dict):  # per mode: {router: [...], peer: [...], client: ...}
            endpoints = endpoints.get(self.mode or "peer", [])
        if not isinstance(endpoints, list):
            return []
        return [str(e) for e in endpoints if not str(e).split("#")[0].endswith(":0")]

    async def open(self, batched: bool = False) -> ZenohTransport:
        """A session; ``batched`` for a process that hears thousands of samples a second
        (see swarmctl.gossip.zenoh_transport)."""
        try:
            config = zenoh_config(
                self.file, mode=self.mode, connect=self.connect, listen=self.listen,
                multicast_scouting=False if not self.file else None,
            )  # fmt: skip
            if not self.file:  # a router back (or a standby up) is used within ~1 s, not 4 s
                config.insert_json5("connect/retry", json.dumps(RECONNECT))
            return await ZenohTransport.open(config, OPEN_TIMEOUT_S, batched)
        except TimeoutError:
            raise SessionError(f"zenoh session did not open within {OPEN_TIMEOUT_S:g} s") from None
        except Exception as err:  # zenoh.ZError: bad endpoint, no router to connect to
            raise SessionError(f"cannot open a zenoh session: {err}") from None


def fleet_of(config: Config) -> FleetSettings:
    """The config's fleet section; flying or commanding needs one."""
    if config.fleet is None:
        raise SessionError("config has no fleet section (origin, key_file, size): cannot fly")
    return config.fleet


def fleet_key(config: Config) -> FleetKey:
    """The fleet's key from the file the config names (one line if it cannot be used)."""
    try:
        return FleetKey.from_file(fleet_of(config).key_file)
    except ValueError as err:
        raise SessionError(str(err)) from None


def command_key(config: Config, private: bool) -> CommandKey:
    """The ground station's command key from the config's files: its private half (a
    ground station that commands) or its public half (a drone); one line if not usable."""
    fleet = fleet_of(config)
    path = fleet.command_secret_file if private else fleet.command_key_file
    try:
        return CommandKey.from_file(path, private)
    except ValueError as err:
        raise SessionError(f"{err}; swarmctl keys init DIR writes the keys") from None


def check_unsigned_states(config: Config, zenoh: ZenohOptions) -> None:
    """``gossip.sign_states: false`` only on loopback: unsigned states from a radio network
    would let anyone in range steer the separation and the forces."""
    if config.gossip.sign_states or zenoh.loopback_only():
        return
    raise SessionError(
        "gossip.sign_states: false is allowed only on loopback (every zenoh endpoint on "
        "127.0.0.1 or ::1, no zenoh file)"
    )
