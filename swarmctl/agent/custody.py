"""The agent's custody of its drone, on disk: what it last did with it, for the next agent.

An agent restarted on an airborne drone finds it in some mode. Whether a hold there is
the one its own death caused (take it back) or a pilot's, an operator's or a failsafe's
(leave it) is not in the mode: it is in what the previous agent was doing, which it wrote
here at every change (``decide``'s ``AgentState.custody``). A record is only believed for
the same vehicle and the same autopilot boot (its system id, and when it booted by its
own clock): a rebooted autopilot, another drone or a stale file from another flight count
as no record.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

from swarmctl.agent.phases import Custody
from swarmctl.gossip.keyfiles import write_file
from swarmctl.vehicle.link import VehicleLink

_log = logging.getLogger(__name__)
SAME_BOOT_S = 10.0  # two estimates of the boot's wall time this close: the same boot


def default_dir() -> Path:
    """``$XDG_STATE_HOME/swarmctl``, else ``~/.local/state/swarmctl``."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "swarmctl"


def state_folder(folder: str) -> Path:
    """The agent's state folder (``agent.state_dir``; '' is ``default_dir()``)."""
    return Path(folder).expanduser() if folder else default_dir()


class CustodyFile:
    """``agent-<id>.json`` in the agent's state folder; a file that cannot be written is
    warned about once (the agent flies on, only a restart then knows less)."""

    def __init__(
        self, folder: str, node_id: int, wall: Callable[[], float] = time.time,
        mono: Callable[[], float] = time.monotonic,
    ) -> None:  # fmt: skip
        self.path = state_folder(folder) / f"agent-{node_id}.json"
        self._wall, self._mono = wall, mono
        self._warned = False

    def _boot_at(self, link: VehicleLink) -> float | None:
        """When the autopilot booted, on the wall clock (None: its clock is not known)."""
        tel = link.latest
        if tel is None or not math.isfinite(tel.vehicle_time_s):
            return None
        return self._wall() - (self._mono() - tel.time_s) - tel.vehicle_time_s

    def save(self, custody: Custody, link: VehicleLink) -> None:
        record = {"custody": custody.value, "sysid": link.system_id,
                  "boot_at": self._boot_at(link), "t": self._wall()}  # fmt: skip
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_file(self.path, json.dumps(record), 0o644)
        except OSError as err:
            if not self._warned:
                self._warned = True
                _log.warning("custody not recorded at %s: %s (a restarted agent will leave"
                             " any hold it finds alone)", self.path, err)  # fmt: skip

    def load(self, link: VehicleLink) -> Custody:
        """The recorded custody if it is this vehicle's, of this boot; else NONE."""
        try:
            record = json.loads(self.path.read_text(encoding="ascii"))
            custody = Custody(record["custody"])
            sysid, boot_at = record["sysid"], record["boot_at"]
        except FileNotFoundError:
            return Custody.NONE
        except (OSError, ValueError, KeyError, TypeError) as err:
            _log.warning("custody record %s unreadable (%s): ignored", self.path, err)
            return Custody.NONE
        if sysid != link.system_id:
            return Custody.NONE
        now_boot = self._boot_at(link)
        if (boot_at is None) != (now_boot is None):
            return Custody.NONE
        if boot_at is not None and now_boot is not None and abs(boot_at - now_boot) > SAME_BOOT_S:
            return Custody.NONE
        return custody
