"""Frame conversions against known points (WGS-84 values from geodesy references)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.geo import GeoOrigin, enu_to_geodetic, enu_to_ned, geodetic_to_enu, ned_to_enu

EQUATOR = GeoOrigin(0.0, 0.0, 0.0)
ZURICH = GeoOrigin(47.397742, 8.545594, 488.0)


def test_known_distances_on_the_ellipsoid():
    # One degree of latitude from the equator is 110,574 m of meridian arc (WGS-84) and
    # one degree of longitude 111,319.5 m of equator; the tangent-plane (ENU) coordinate
    # of those points is shorter than the arc by a few metres (R (x - sin x)), hence 30 m.
    e, n, u = geodetic_to_enu(1.0, 0.0, 0.0, EQUATOR)
    assert n == pytest.approx(110_574, abs=30) and n < 110_574 and abs(e) < 1e-6
    e, n, u = geodetic_to_enu(0.0, 1.0, 0.0, EQUATOR)
    assert e == pytest.approx(111_319.5, abs=30) and e < 111_319.5
    assert u < 0  # the curved surface falls away below the tangent plane


def test_the_origin_is_zero_and_up_is_altitude():
    assert geodetic_to_enu(*ZURICH, ZURICH) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    assert geodetic_to_enu(47.397742, 8.545594, 498.0, ZURICH).up_m == pytest.approx(10.0)
    # 0.001 deg north at 47.4 N is 111.2 m; 0.001 deg east is cos(47.4 deg) * 111.3 m = 75.4 m
    e, n, _ = geodetic_to_enu(47.398742, 8.546594, 488.0, ZURICH)
    assert n == pytest.approx(111.2, abs=0.2) and e == pytest.approx(75.4, abs=0.2)


@given(st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(-100, 500))
def test_round_trip_through_geodetic(east, north, up):
    back = geodetic_to_enu(*enu_to_geodetic(east, north, up, ZURICH), ZURICH)
    assert back == pytest.approx((east, north, up), abs=1e-3)


def test_enu_and_ned_vectors():
    assert enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)  # north = y, east = x, down = -z
    assert ned_to_enu(2.0, 1.0, -3.0) == (1.0, 2.0, 3.0)


def test_origin_check():
    assert ZURICH.check() is ZURICH
    with pytest.raises(ValueError, match="outside"):
        GeoOrigin(95.0, 0.0, 0.0).check()
