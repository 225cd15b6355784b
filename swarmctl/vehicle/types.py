"""What a vehicle link deals in: modes, telemetry in the swarm frame, errors.

Everything here is autopilot-neutral: adapters map ArduPilot and PX4 specifics onto it.
Units are in the names; positions and velocities are swarm ENU (see ``swarmctl.geo``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

from swarmctl.core.georef import Attitude
from swarmctl.geo import Enu


class Autopilot(enum.StrEnum):
    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    OTHER = "other"


class FlightMode(enum.StrEnum):
    """What the autopilot is doing, whatever it calls it."""

    UNKNOWN = "unknown"
    MANUAL = "manual"  # pilot modes: STABILIZE, ALT_HOLD, POSCTL, ...
    GUIDED = "guided"  # external velocity control: ArduPilot GUIDED, PX4 OFFBOARD
    TAKEOFF = "takeoff"
    HOLD = "hold"  # LOITER, BRAKE, POSHOLD; PX4 AUTO.LOITER ("Hold")
    LAND = "land"
    RTL = "rtl"
    MISSION = "mission"
    OTHER = "other"


class LandedState(enum.StrEnum):
    UNKNOWN = "unknown"
    ON_GROUND = "on_ground"
    TAKING_OFF = "taking_off"
    IN_AIR = "in_air"
    LANDING = "landing"


@dataclass(frozen=True, slots=True)
class Telemetry:
    """One snapshot of a vehicle, in the swarm frame, as last heard."""

    time_s: float  # link clock when the position arrived
    position: Enu  # metres from the fleet origin; up is above the origin's altitude
    altitude_rel_m: float  # above the vehicle's home
    velocity: Enu  # m/s
    heading_deg: float  # compass, 0 = north, clockwise
    armed: bool
    mode: FlightMode
    landed: LandedState
    battery_remaining: float  # 0..1, NaN when unknown
    battery_voltage_v: float  # NaN when unknown
    gps_fix: int  # GPS_FIX_TYPE: 3 = 3D fix
    satellites: int
    vehicle_time_s: float = math.nan  # the autopilot's own clock (boot time), if it says
    failsafe: bool = False  # the autopilot says one of its failsafes is acting (it chose the mode)
    rc_link: bool | None = None  # a pilot's transmitter is heard; None: the link cannot tell
    # roll, pitch, yaw (rad, NED) from ATTITUDE at this position's time; None: not heard
    # (a camera's pixel sighting needs it: docs/detections.md)
    attitude: Attitude | None = None

    @property
    def speed_h_m_s(self) -> float:
        return math.hypot(self.velocity.east_m, self.velocity.north_m)


@dataclass(frozen=True, slots=True)
class LossHold:
    """What the autopilot does by itself when the setpoint stream falls silent for
    ``timeout_s``: it leaves velocity control for ``mode`` (PX4's offboard loss: Hold).
    The one hold an agent may take back by itself, when its own silence caused it."""

    mode: FlightMode
    timeout_s: float


class Setpoint(NamedTuple):
    """What the setpoint stream sends: a velocity, and optionally the acceleration that
    goes with it as feed-forward (a turning velocity needs one, or the autopilot lags)."""

    velocity: Enu  # m/s
    accel: Enu | None = None  # m/s^2; None: velocity only


class VehicleError(Exception):
    """Base of everything a vehicle link raises on purpose."""


class NoHeartbeat(VehicleError):
    """No autopilot heartbeat within the deadline."""


class CommandTimeout(VehicleError):
    """No answer (or no effect) within the deadline."""


class LinkLost(CommandTimeout):
    """The autopilot went silent (nothing heard for heartbeat_timeout_s), so a command was
    not even tried. A CommandTimeout: adapters that only notice the silence by waiting
    raise the plain CommandTimeout instead."""


class CommandDenied(VehicleError):
    """The autopilot answered, and the answer was no."""

    def __init__(self, command: str, result: str, detail: str = "") -> None:
        self.command, self.result = command, result
        super().__init__(f"{command} refused: {result}{f' ({detail})' if detail else ''}")


class NotReady(VehicleError):
    """The vehicle did not become ready to fly within the deadline; says what is missing."""


@dataclass(frozen=True, slots=True)
class FailsafeCheck:
    """One autopilot parameter this controller relies on when it dies (what it stops the
    drone with): the value wanted, the one found, and whether this link set it."""

    param: str
    wanted: float
    found: float | None  # None: could not be read
    applied: bool = False  # this link wrote ``wanted`` (and the autopilot echoed it)
    why: str = ""  # what the parameter does for us, for the log line

    @property
    def ok(self) -> bool:
        return self.found is not None and math.isclose(self.found, self.wanted, abs_tol=1e-3)

    def describe(self) -> str:
        found = "unreadable" if self.found is None else f"{self.found:g}"
        if self.ok:
            return f"{self.param}={self.wanted:g}" + (" (set)" if self.applied else "")
        return f"{self.param} is {found}, wanted {self.wanted:g} ({self.why})"
