"""One profile per autopilot (``base.Profile``), chosen from the heartbeat: the vehicle
links never branch on the autopilot. A third autopilot is one new module here that
defines ``PROFILE`` (and its name in ``vehicle.types.Autopilot``)."""

from __future__ import annotations

import importlib
import pkgutil

from swarmctl.vehicle.autopilots.base import Profile
from swarmctl.vehicle.types import Autopilot


def _found() -> dict[Autopilot, Profile]:
    profiles = {}
    for info in pkgutil.iter_modules(__path__):
        if info.name != "base":
            profile = importlib.import_module(f"{__name__}.{info.name}").PROFILE
            profiles[profile.autopilot] = profile
    return profiles


PROFILES = _found()
KNOWN = ", ".join(sorted(p.title for p in PROFILES.values()))


def profile(autopilot: Autopilot) -> Profile:
    """The profile of ``autopilot`` (KeyError for one without)."""
    return PROFILES[autopilot]


def for_heartbeat(mav_autopilot: int) -> Profile | None:
    """The profile of the autopilot a heartbeat names (its MAV_AUTOPILOT), if any."""
    return next((p for p in PROFILES.values() if p.mav_autopilot == mav_autopilot), None)
