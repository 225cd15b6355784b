"""A detector's sightings, read and checked (swarmctl.agent.sightings): what is taken,
and every way a bad one is refused with its cause."""

from __future__ import annotations

import json
import math

import pytest

from swarmctl.agent.sightings import Flood, Refused, parse

NOW = 1_800_000_000.0


def test_a_geolocated_sighting_and_the_frame_time_default():
    s = parse(b'{"kind": "fire", "confidence": 0.8, "lat": 47.39, "lon": 8.54}', NOW)
    assert (s.kind, s.confidence, s.t, s.lat, s.lon, s.geolocated) == (
        "fire", 0.8, NOW, 47.39, 8.54, True)  # fmt: skip
    assert s.sigma_m is None


def test_a_bearing_sighting_in_radians():
    s = parse({"kind": "person", "confidence": 1, "t": NOW - 0.5, "bearing_deg": -90,
               "depression_deg": 30, "sigma_m": 4}, NOW)  # fmt: skip
    assert s.bearing == pytest.approx(-math.pi / 2) and s.depression == pytest.approx(math.pi / 6)
    assert (s.t, s.sigma_m, s.geolocated) == (NOW - 0.5, 4.0, False)


def test_a_camera_pixel():
    s = parse({"kind": "smoke", "confidence": 0.4, "u": 700.5, "v": 12}, NOW)
    assert (s.u, s.v, s.geolocated, s.bearing) == (700.5, 12.0, False, None)


GOOD = {"kind": "fire", "confidence": 0.5, "lat": 47.0, "lon": 8.0}
PIXEL = {"kind": "fire", "confidence": 0.5, "u": 10, "v": 10}
RAY = {"kind": "fire", "confidence": 0.5, "bearing_deg": 0}


@pytest.mark.parametrize(
    ("data", "cause"),
    [
        (b"fire at the barn", "not JSON"),
        (b"\xff\xfe", "not JSON"),
        (b"[1, 2]", "not a JSON object"),
        (b"x" * 5000, "too long"),
        ({**GOOD, "colour": "red"}, "unknown field"),
        (b'{"kind": "fire", "confidence": NaN, "lat": 47, "lon": 8}', "not finite"),
        (b'{"kind": "fire", "confidence": 0.5, "lat": Infinity, "lon": 8}', "not finite"),
        ({**GOOD, "confidence": 1.5}, "confidence outside 0..1"),
        ({**GOOD, "confidence": -0.1}, "confidence outside 0..1"),
        ({**GOOD, "confidence": True}, "not a number"),
        ({**GOOD, "confidence": "high"}, "not a number"),
        ({"kind": "fire", "lat": 47.0, "lon": 8.0}, "missing field"),
        ({**GOOD, "kind": ""}, "bad kind"),
        ({**GOOD, "kind": "x" * 65}, "bad kind"),
        ({**GOOD, "kind": "fire\n"}, "bad kind"),
        ({**GOOD, "kind": 7}, "bad kind"),
        ({"kind": "fire", "confidence": 0.5, "lat": 47.0}, "no place"),
        ({"kind": "fire", "confidence": 0.5}, "no place"),
        ({**GOOD, "bearing_deg": 0, "depression_deg": 10}, "no place"),
        ({**GOOD, "lat": 91.0}, "not a place on Earth"),
        ({**RAY, "depression_deg": 0}, "at or above the horizon"),
        ({**RAY, "depression_deg": -5}, "at or above the horizon"),
        ({**GOOD, "t": NOW + 10}, "frame time off the clock"),
        ({**GOOD, "t": NOW - 60}, "frame time off the clock"),
        ({**GOOD, "sigma_m": -1}, "bad sigma_m"),
        ({**PIXEL, "u": -1}, "not a pixel"),
        (b'{"kind": "fire", "confidence": 1, "t": 1' + b"0" * 400 + b', "lat": 1, "lon": 2}',
         "not finite"),
        (b"[" * 5000, "too long"),
        (b"[" * 4000, "not JSON"),
        ({"kind": "fire", "confidence": 0.5, "u": 10}, "no place"),
        ({**PIXEL, "lat": 47.0, "lon": 8.0}, "no place"),
    ],
)  # fmt: skip
def test_bad_sightings_are_refused_with_their_cause(data, cause):
    with pytest.raises(Refused) as refused:
        parse(data, NOW)
    assert refused.value.cause == cause


def test_the_datagram_and_the_object_read_alike():
    assert parse(json.dumps(GOOD).encode(), NOW) == parse(dict(GOOD), NOW)


def test_a_flood_is_cut_to_its_rate():
    flood = Flood(50.0)
    burst = [flood.admit(10.0) for _ in range(80)]  # at one instant: the burst only
    assert burst.count(True) == 50
    assert not flood.admit(10.0)
    assert [flood.admit(10.5) for _ in range(40)].count(True) == 25  # 50/s refills it
    assert flood.admit(20.0)
    slow = Flood(0.5)  # one every 2 s, never none at all
    assert [slow.admit(t) for t in (0.0, 1.0, 2.0)] == [True, False, True]
