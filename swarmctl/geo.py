"""Frames, in one place: geodetic <-> swarm ENU, and ENU <-> NED vectors.

The swarm frame is local ENU (x east, y north, z up, metres) about one geodetic origin
shared by the whole fleet. Autopilots report geodetic positions (GLOBAL_POSITION_INT);
each one's LOCAL_POSITION_NED is relative to its own EKF origin and is never used across
drones. MAVLink velocities are NED. Conversions go through pymap3d (WGS-84), never
hand-written spherical approximations.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import pymap3d


class GeoOrigin(NamedTuple):
    """The fleet's shared origin: degrees, degrees, metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def check(self) -> GeoOrigin:
        """This origin, or ValueError if it is not a place on Earth."""
        if not (-90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"origin {self} is outside latitude/longitude ranges")
        if not all(math.isfinite(v) for v in self):
            raise ValueError(f"origin {self} must be finite")
        return self


class Enu(NamedTuple):
    east_m: float
    north_m: float
    up_m: float


class Ned(NamedTuple):
    north: float
    east: float
    down: float


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float, origin: GeoOrigin) -> Enu:
    """A geodetic point (AMSL altitude, as the origin's) in the swarm frame."""
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, *origin)
    return Enu(float(e), float(n), float(u))


def enu_to_geodetic(east_m: float, north_m: float, up_m: float, origin: GeoOrigin):
    """A swarm-frame point as (lat_deg, lon_deg, alt_m AMSL)."""
    lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, *origin)
    return float(lat), float(lon), float(alt)


def enu_to_ned(east: float, north: float, up: float) -> Ned:
    """A vector (velocity, offset) from ENU to NED: north = y, east = x, down = -z."""
    return Ned(north, east, -up)


def ned_to_enu(north: float, east: float, down: float) -> Enu:
    """A vector from NED to ENU: x = east, y = north, z = -down."""
    return Enu(east, north, -down)
