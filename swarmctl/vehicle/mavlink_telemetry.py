"""Telemetry in the swarm frame from the MAVLink messages the pymavlink adapter keeps."""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

from swarmctl.core.georef import Attitude
from swarmctl.geo import GeoOrigin, geodetic_to_enu, ned_to_enu
from swarmctl.vehicle.types import FlightMode, LandedState, Telemetry

KEPT = ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE", "HOME_POSITION", "EKF_STATUS_REPORT",
        "ATTITUDE")  # fmt: skip
ATTITUDE_WITHIN_MS = 250  # an ATTITUDE this close to the position's time is its attitude
LANDED = {
    M.MAV_LANDED_STATE_ON_GROUND: LandedState.ON_GROUND,
    M.MAV_LANDED_STATE_IN_AIR: LandedState.IN_AIR,
    M.MAV_LANDED_STATE_TAKEOFF: LandedState.TAKING_OFF,
    M.MAV_LANDED_STATE_LANDING: LandedState.LANDING,
}
_UNKNOWN_U16 = 0xFFFF


def telemetry_from(
    gpi: Any,
    msgs: dict[str, Any],
    armed: bool,
    mode: FlightMode,
    origin: GeoOrigin,
    now: float,
    failsafe: bool = False,
    rc_link: bool | None = None,
) -> Telemetry:
    """A snapshot at a GLOBAL_POSITION_INT: position through pymap3d against the fleet
    origin (never LOCAL_POSITION_NED), the rest from the latest kept messages."""
    status, gps, ext = (
        msgs.get("SYS_STATUS"),
        msgs.get("GPS_RAW_INT"),
        msgs.get("EXTENDED_SYS_STATE"),
    )
    att = msgs.get("ATTITUDE")
    attitude = (
        Attitude(att.roll, att.pitch, att.yaw)
        if att is not None and abs(att.time_boot_ms - gpi.time_boot_ms) <= ATTITUDE_WITHIN_MS
        else None
    )
    battery = status.battery_remaining if status else -1
    voltage = status.voltage_battery if status else _UNKNOWN_U16
    return Telemetry(
        time_s=now,
        position=geodetic_to_enu(gpi.lat / 1e7, gpi.lon / 1e7, gpi.alt / 1000.0, origin),
        altitude_rel_m=gpi.relative_alt / 1000.0,
        velocity=ned_to_enu(gpi.vx / 100.0, gpi.vy / 100.0, gpi.vz / 100.0),
        heading_deg=gpi.hdg / 100.0 if gpi.hdg != _UNKNOWN_U16 else math.nan,
        armed=armed,
        mode=mode,
        landed=LANDED.get(ext.landed_state, LandedState.UNKNOWN) if ext else LandedState.UNKNOWN,
        battery_remaining=battery / 100.0 if battery >= 0 else math.nan,
        battery_voltage_v=voltage / 1000.0 if voltage != _UNKNOWN_U16 else math.nan,
        gps_fix=gps.fix_type if gps else 0,
        satellites=gps.satellites_visible if gps else 0,
        vehicle_time_s=gpi.time_boot_ms / 1000.0,
        failsafe=failsafe,
        rc_link=rc_link,
        attitude=attitude,
    )
