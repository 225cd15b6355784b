"""Geo-referencing a camera's sighting (swarmctl.core.georef) against independent code:
pymap3d for where the target lies on the WGS84 ellipsoid as seen from the drone, scipy's
rotations for the attitude and the camera mount."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from scipy.spatial.transform import Rotation

from swarmctl.core.georef import (
    Attitude,
    Intrinsics,
    Mount,
    bearing_ray_ned,
    ground_offset,
    pixel_ray_ned,
)

CAMERA = Intrinsics(fx=800.0, fy=800.0, cx=640.0, cy=360.0)
DRONE = (47.3977, 8.5456, 520.0)  # lat, lon, alt AMSL
GROUND_ALT = 488.0  # the take-off ground: the drone flies 32 m above it


def pixel_of(target_ned: np.ndarray, att: Attitude, mount: Mount) -> tuple[float, float]:
    """The pixel that sees ``target_ned`` (from the drone), with scipy's rotations."""
    body_to_ned = Rotation.from_euler("ZYX", [att.yaw, att.pitch, att.roll])
    cam_to_body = Rotation.from_euler("ZYX", [mount.pan, -mount.tilt, mount.roll])
    in_body = body_to_ned.inv().apply(target_ned)
    mounted = cam_to_body.inv().apply(in_body)  # x forward, y right, z down of the camera
    right, down, forward = mounted[1], mounted[2], mounted[0]
    assert forward > 0, "the target is behind the camera"
    return CAMERA.cx + CAMERA.fx * right / forward, CAMERA.cy + CAMERA.fy * down / forward


@pytest.mark.parametrize(
    ("att", "mount", "az_deg", "ground_range_m"),
    [
        (Attitude(0.0, 0.0, 0.0), Mount(tilt=math.radians(30)), 0.0, 60.0),
        (Attitude(math.radians(8), math.radians(-5), math.radians(63)),
         Mount(tilt=math.radians(20), pan=math.radians(-15)), 40.0, 90.0),
        (Attitude(math.radians(-12), math.radians(10), math.radians(-140)),
         Mount(tilt=math.radians(45), pan=math.radians(30), roll=math.radians(3)), -100.0, 40.0),
        (Attitude(math.radians(3), math.radians(4), math.radians(200)),
         Mount(tilt=math.radians(18)), 200.0, 95.0),
    ],
)  # fmt: skip
def test_a_pixel_lands_where_pymap3d_puts_the_target(att, mount, az_deg, ground_range_m):
    """Targets on the ground around the drone, up to ~100 m slant range, seen with roll,
    pitch, yaw and a panned, tilted, rolled camera: placed within 0.5 m."""
    lat, lon, _ = pymap3d.enu2geodetic(
        ground_range_m * math.sin(math.radians(az_deg)),
        ground_range_m * math.cos(math.radians(az_deg)), GROUND_ALT - DRONE[2], *DRONE,
    )  # fmt: skip
    # the target back on the take-off ground's ellipsoid height, as pymap3d sees it
    n, e, d = pymap3d.geodetic2ned(lat, lon, GROUND_ALT, *DRONE)
    u, v = pixel_of(np.array([n, e, d]), att, mount)
    assert 0 <= u <= 2 * CAMERA.cx and 0 <= v <= 2 * CAMERA.cy, "off the image"
    offset = ground_offset(pixel_ray_ned(u, v, CAMERA, mount, att), DRONE[2] - GROUND_ALT)
    assert offset is not None
    slant = math.sqrt(n * n + e * e + d * d)
    assert slant <= 110.0
    assert math.dist(offset, (e, n)) < 0.5, (offset, (e, n))


def test_straight_down_and_the_image_axes():
    """A camera pointing down on a drone facing east: the image's right is south, its
    top is east."""
    down, east_facing = Mount(tilt=math.pi / 2), Attitude(0.0, 0.0, math.pi / 2)
    centre = ground_offset(pixel_ray_ned(640, 360, CAMERA, down, east_facing), 50.0)
    assert centre == pytest.approx((0.0, 0.0), abs=1e-9)
    right = ground_offset(pixel_ray_ned(640 + 80, 360, CAMERA, down, east_facing), 50.0)
    assert right == pytest.approx((0.0, -5.0), abs=1e-9)  # 80 px / 800 px * 50 m, south
    top = ground_offset(pixel_ray_ned(640, 360 - 80, CAMERA, down, east_facing), 50.0)
    assert top == pytest.approx((5.0, 0.0), abs=1e-9)


def test_a_bearing_and_depression():
    """45 deg below the horizon, 90 deg right of a north-facing nose, 30 m up: 30 m east."""
    ray = bearing_ray_ned(math.radians(90), math.radians(45), 0.0)
    assert ground_offset(ray, 30.0) == pytest.approx((30.0, 0.0), abs=1e-9)


def test_no_ground_at_or_above_the_horizon_or_without_height():
    level = bearing_ray_ned(0.0, 0.0, 0.0)
    up = bearing_ray_ned(0.0, -0.1, 0.0)
    assert ground_offset(level, 30.0) is None and ground_offset(up, 30.0) is None
    assert ground_offset(bearing_ray_ned(0.0, 0.5, 0.0), 0.0) is None
