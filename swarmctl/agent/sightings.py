"""What a detector reports, read and checked (pure: no I/O; the clock comes in).

A detector is another process on the companion computer (or a Python object in this
one): it sends one JSON object per sighting (docs/detections.md). Anything that is not a
sighting a drone could mean is refused with its cause, never half-taken: the agent must
not put a wrong "fire here" on the operator's map.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

MAX_KIND = 64
MAX_DATAGRAM = 4096  # bytes: a sighting is ~100
FUTURE_S = 2.0  # a frame time this far ahead of the agent's clock is a wrong clock
PAST_S = 30.0  # ... this far behind: the drone's position then is no longer known
_WHERE_GEO = frozenset({"lat", "lon"})
_WHERE_BEARING = frozenset({"bearing_deg", "depression_deg"})
_WHERE_PIXEL = frozenset({"u", "v"})
_WHERE = (_WHERE_GEO, _WHERE_BEARING, _WHERE_PIXEL)
_COMMON = frozenset({"kind", "confidence", "t", "sigma_m"})
FIELDS = _COMMON.union(*_WHERE)
MAX_PIXEL = 100_000


class Refused(ValueError):
    """A sighting not taken; ``cause`` is the short name it is counted under."""

    def __init__(self, cause: str, detail: str = "") -> None:
        super().__init__(f"{cause}: {detail}" if detail else cause)
        self.cause = cause


@dataclass(frozen=True, slots=True)
class Sighting:
    """One checked sighting: ``lat``/``lon`` when the detector geo-located it, else the
    ray ``bearing``/``depression`` (radians) from the drone at time ``t``, or the pixel
    ``u``/``v`` of the drone's camera (``agent.detections.camera``)."""

    kind: str
    confidence: float
    t: float  # the frame's time (the fleet's clock, Unix seconds)
    sigma_m: float | None = None  # the detector's own uncertainty of the place, if it says
    lat: float | None = None
    lon: float | None = None
    bearing: float | None = None  # clockwise from the nose
    depression: float | None = None  # below the horizon
    u: float | None = None  # pixel column, from the image's left
    v: float | None = None  # pixel row, from its top

    @property
    def geolocated(self) -> bool:
        return self.lat is not None


def _number(obj: dict[str, Any], name: str) -> float | None:
    if name not in obj:
        return None
    value = obj[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise Refused("not a number", name)
    try:
        number = float(value)  # an integer of 400 digits overflows
    except OverflowError:
        raise Refused("not finite", name) from None
    if not math.isfinite(number):
        raise Refused("not finite", name)
    return number


def parse(data: bytes | str | dict[str, Any], now: float) -> Sighting:
    """The sighting in ``data`` (a datagram, or the object an in-process detector
    gives), or ``Refused``. ``now``: the agent's clock, the frame time's default."""
    if isinstance(data, dict):
        obj: Any = data
    else:
        if len(data) > MAX_DATAGRAM:
            raise Refused("too long", f"{len(data)} bytes")
        try:
            obj = json.loads(data)  # NaN and Infinity parse; they are refused below
        except (ValueError, UnicodeDecodeError, RecursionError):  # 4096 nested [[[ too
            raise Refused("not JSON") from None
    if not isinstance(obj, dict):
        raise Refused("not a JSON object")
    unknown = sorted(set(obj) - FIELDS)
    if unknown:
        raise Refused("unknown field", unknown[0])
    kind = obj.get("kind")
    if not isinstance(kind, str) or not 0 < len(kind) <= MAX_KIND or not kind.isprintable():
        raise Refused("bad kind", f"a label of 1-{MAX_KIND} printable characters is needed")
    confidence = _number(obj, "confidence")
    if confidence is None:
        raise Refused("missing field", "confidence")
    if not 0.0 <= confidence <= 1.0:
        raise Refused("confidence outside 0..1", f"{confidence:g}")
    t = _number(obj, "t")
    t = now if t is None else t
    if not now - PAST_S <= t <= now + FUTURE_S:
        raise Refused("frame time off the clock", f"{t - now:+.1f} s")
    sigma = _number(obj, "sigma_m")
    if sigma is not None and not 0.0 <= sigma <= 1e4:
        raise Refused("bad sigma_m", f"{sigma:g}")
    given = [where & set(obj) for where in _WHERE]
    whole = [g == w for g, w in zip(given, _WHERE, strict=True)]
    if sum(bool(g) for g in given) != 1 or not any(whole):  # one place, with both its fields
        raise Refused("no place", "give lat and lon, bearing_deg and depression_deg, or u and v")
    geo, ray, _ = given
    common = {"kind": kind, "confidence": confidence, "t": t, "sigma_m": sigma}
    if geo:
        lat, lon = _number(obj, "lat"), _number(obj, "lon")
        assert lat is not None and lon is not None
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise Refused("not a place on Earth", f"{lat:g}, {lon:g}")
        return Sighting(**common, lat=lat, lon=lon)
    if not ray:
        u, v = _number(obj, "u"), _number(obj, "v")
        assert u is not None and v is not None
        if not (0 <= u <= MAX_PIXEL and 0 <= v <= MAX_PIXEL):
            raise Refused("not a pixel", f"{u:g}, {v:g}")
        return Sighting(**common, u=u, v=v)
    bearing, depression = _number(obj, "bearing_deg"), _number(obj, "depression_deg")
    assert bearing is not None and depression is not None
    if not 0.0 < depression <= 90.0:
        raise Refused("at or above the horizon", f"depression {depression:g} deg")
    return Sighting(**common, bearing=math.radians(bearing), depression=math.radians(depression))


class Flood:
    """At most ``rate`` sightings a second, with a burst of as many (a token bucket):
    a detector gone wild must not fill the radio or the queue."""

    def __init__(self, rate: float) -> None:
        self.rate, self.burst = rate, max(rate, 1.0)  # below 1/s: still one at a time
        self._tokens, self._at = self.burst, -math.inf

    def admit(self, now: float) -> bool:
        self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate)
        self._at = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False
