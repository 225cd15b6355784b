"""What a vehicle link deals in: modes, telemetry in the swarm frame, settings, errors.

Everything here is autopilot-neutral: adapters map ArduPilot and PX4 specifics onto it.
Units are in the names; positions and velocities are swarm ENU (see ``swarmctl.geo``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Annotated, Literal, NamedTuple

import msgspec
from msgspec import Meta

from swarmctl.geo import Enu, GeoOrigin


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

    @property
    def speed_h_m_s(self) -> float:
        return math.hypot(self.velocity.east_m, self.velocity.north_m)


class Setpoint(NamedTuple):
    """What the setpoint stream sends: a velocity, and optionally the acceleration that
    goes with it as feed-forward (a turning velocity needs one, or the autopilot lags)."""

    velocity: Enu  # m/s
    accel: Enu | None = None  # m/s^2; None: velocity only


Positive = Annotated[float, Meta(gt=0)]


class LinkOptions(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How a link talks to its vehicle (the config's ``link`` section); defaults are safe
    for a multicopter swarm."""

    setpoint_rate_hz: Annotated[float, Meta(ge=10, le=50)] = 20.0  # >= 10 Hz, SPEC 5
    setpoint_timeout_s: Positive = 1.0  # stale controller -> zero velocity after this
    max_speed_m_s: Positive = 15.0  # horizontal clamp (S_max)
    max_climb_m_s: Positive = 3.0  # vertical clamp, up and down
    heartbeat_timeout_s: Positive = 3.0  # no heartbeat for this long: link lost
    command_timeout_s: Positive = 5.0  # one command, retries included
    telemetry_rate_hz: Annotated[float, Meta(gt=0, le=50)] = 10.0
    # Ask the autopilot to stop streams the agent never reads (ATTITUDE, LOCAL_POSITION_NED,
    # VFR_HUD) on this link: half the MAVLink it parses; set back to their defaults when the
    # link closes. Only for a link nobody else reads: a ground station behind mavlink-router
    # on the same port would lose them meanwhile. The pymavlink link only (MAVSDK sets its
    # own rates).
    stop_unused_streams: bool = False
    takeoff_timeout_s: Positive = 60.0
    mode_timeout_s: Positive = 5.0  # a mode change to show in the heartbeat
    altitude_tolerance_m: Positive = 0.5  # takeoff is done this close to the target
    max_accel_m_s2: Positive = 3.0  # clamp of the acceleration feed-forward (horizontal)
    # The autopilot's own last line when this controller dies (README "Connecting a real
    # drone"): set at connect ("set"), or only read back and warned about ("verify").
    autopilot_failsafe: Literal["set", "verify"] = "set"
    guided_timeout_s: Annotated[float, Meta(ge=0.1, le=5.0)] = 0.4  # ArduCopter GUID_TIMEOUT
    offboard_loss_timeout_s: Annotated[float, Meta(ge=0.1, le=5.0)] = 0.5  # PX4 COM_OF_LOSS_T


class LinkSettings(LinkOptions, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The options plus what is particular to one vehicle of one fleet."""

    origin: GeoOrigin  # the fleet's shared ENU origin
    vehicle_sysid: Annotated[int, Meta(ge=1, le=255)] | None = None  # None: the first heard

    def __post_init__(self) -> None:
        GeoOrigin(*self.origin).check()

    @classmethod
    def of(
        cls, options: LinkOptions, origin: GeoOrigin, vehicle_sysid: int | None = None
    ) -> LinkSettings:
        fields = {f: getattr(options, f) for f in options.__struct_fields__}
        return cls(origin=origin, vehicle_sysid=vehicle_sysid, **fields)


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
