"""How a vehicle link talks to its autopilot: the config's ``link`` section, and one
vehicle's link settings (the fleet's origin, its system id). Read by ``swarmctl.config``."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from swarmctl.geo import GeoOrigin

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
    # Ask the autopilot to stop streams the agent does not need (ATTITUDE, LOCAL_POSITION_NED,
    # VFR_HUD) on this link: half the MAVLink it parses; set back to their defaults when the
    # link closes. Not with a camera detector: its pixel sightings need ATTITUDE. Only for a
    # link nobody else reads: a ground station behind mavlink-router on the same port would
    # lose them meanwhile. The pymavlink link only (MAVSDK sets its own rates).
    stop_unused_streams: bool = False
    takeoff_timeout_s: Positive = 60.0
    mode_timeout_s: Positive = 5.0  # a mode change to show in the heartbeat
    altitude_tolerance_m: Positive = 0.5  # takeoff is done this close to the target
    max_accel_m_s2: Positive = 3.0  # clamp of the acceleration feed-forward (horizontal)
    # The autopilot's own last line when this controller dies (docs/real_drones.md, "The
    # autopilot's own failsafe"): set at connect ("set"), or only read back ("verify"); a
    # take-off is refused while it is not as needed, unless "ignore" (read, and a warning
    # at every take-off: a dead agent may then leave its drone flying)
    autopilot_failsafe: Literal["set", "verify", "ignore"] = "set"
    guided_timeout_s: Annotated[float, Meta(ge=0.1, le=5.0)] = 0.4  # ArduCopter GUID_TIMEOUT
    offboard_loss_timeout_s: Annotated[float, Meta(ge=0.1, le=5.0)] = 0.5  # PX4 COM_OF_LOSS_T
    # PX4's Hold brakes with its auto modes' horizontal acceleration and jerk: its defaults
    # (3 m/s^2, 4 m/s^3) left a dead agent's drone above 0.5 m/s for 4.4-5.8 s from a
    # 5.4 m/s orbit; 5 and 30 stop it in 3.1-3.9 s (docs/real_drones.md)
    px4_hold_accel_m_s2: Annotated[float, Meta(ge=1.0, le=15.0)] = 5.0  # PX4 MPC_ACC_HOR
    px4_hold_jerk_m_s3: Annotated[float, Meta(ge=1.0, le=80.0)] = 30.0  # PX4 MPC_JERK_AUTO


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
