"""Where on the ground a detector's camera saw something (pure: no I/O, no clock).

A sighting is a ray from the drone; the place is where that ray meets flat ground at the
drone's height above the take-off point. Frames: the body is FRD (x forward, y right,
z down), attitude as roll, pitch, yaw (ZYX, radians) from NED, as MAVLink's ATTITUDE; the
camera's frame is the image's (x right, y down, z along the optical axis). The result is
an offset in the swarm's ENU frame, east and north in metres, from the drone.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

# camera frame -> body frame for a camera looking straight ahead (gimbal at zero):
# its optical axis (z) is the body's x, its right (x) the body's y, its down (y) the body's z
_CAMERA_TO_BODY = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
MIN_DOWN = 1e-6  # a ray this close to the horizon never meets the ground


class Attitude(NamedTuple):
    """The vehicle's roll, pitch and yaw (radians; NED, ZYX), as ATTITUDE reports them."""

    roll: float
    pitch: float
    yaw: float


class Intrinsics(NamedTuple):
    """A pinhole camera: focal lengths and principal point, in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float


class Mount(NamedTuple):
    """The camera (or its gimbal) relative to the body, radians: ``tilt`` down from the
    body's x axis (pi/2: looking straight down), ``pan`` right of the nose, ``roll``."""

    tilt: float = 0.0
    pan: float = 0.0
    roll: float = 0.0


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def body_to_ned(att: Attitude) -> np.ndarray:
    return _rz(att.yaw) @ _ry(att.pitch) @ _rx(att.roll)


def camera_to_body(mount: Mount) -> np.ndarray:
    """A tilt down is a negative pitch of the camera about the body's y axis."""
    return _rz(mount.pan) @ _ry(-mount.tilt) @ _rx(mount.roll) @ _CAMERA_TO_BODY


def pixel_ray(u: float, v: float, k: Intrinsics) -> np.ndarray:
    """The unit ray through pixel (u, v), in the camera's frame."""
    ray = np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
    return ray / np.linalg.norm(ray)


def pixel_ray_ned(u: float, v: float, k: Intrinsics, mount: Mount, att: Attitude) -> np.ndarray:
    return body_to_ned(att) @ camera_to_body(mount) @ pixel_ray(u, v, k)


def bearing_ray_ned(bearing: float, depression: float, yaw: float) -> np.ndarray:
    """A ray ``bearing`` (radians, clockwise) from the nose and ``depression`` below the
    horizon: a detector that measures the direction itself (a gimballed sensor)."""
    az = yaw + bearing
    return np.array([math.cos(depression) * math.cos(az),
                     math.cos(depression) * math.sin(az), math.sin(depression)])  # fmt: skip


def ground_offset(ray_ned: np.ndarray, height_m: float) -> tuple[float, float] | None:
    """(east, north) metres from the drone to where ``ray_ned`` meets the ground
    ``height_m`` below; None for a ray at or above the horizon, or no height."""
    down = float(ray_ned[2])
    if down < MIN_DOWN or not height_m > 0:
        return None
    scale = height_m / down
    return float(ray_ned[1] * scale), float(ray_ned[0] * scale)
