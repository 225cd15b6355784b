"""Event models of the paper (eqs. 13-15, SPEC section 8), detection and EDR.

Events are generated from an injected ``np.random.Generator`` in a fixed draw order
(starts, periods, places, then motion), so for one seed the static and mobile models
share start times, periods and places: algorithms and models are compared on common
random numbers. Detection works on recorded tracks, the simulator's and a real flight's
alike.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from swarmctl.core.params import FieldBox


class EventModel(enum.StrEnum):
    STATIC = "static"
    MOBILE = "mobile"
    REGIONAL = "regional"


class EventSet(NamedTuple):
    """m events: start (s), period (s), origin (m, 2) and velocity (m, 2) in ENU metres."""

    start: np.ndarray
    period: np.ndarray
    origin: np.ndarray
    velocity: np.ndarray
    region: np.ndarray  # 0 = A (whole field), 1 = B, 2 = C: the region it was placed in


def region_bounds(box: FieldBox, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corner of the central region covering ``fraction`` of each side."""
    mid = np.array([(box.x_min + box.x_max) / 2, (box.y_min + box.y_max) / 2])
    half = 0.5 * fraction * np.array([box.x_max - box.x_min, box.y_max - box.y_min])
    return mid - half, mid + half


def generate_events(
    rng: np.random.Generator,
    model: EventModel,
    count: int,
    t_sim: float,
    box: FieldBox,
    dt_min: float,
    dt_max: float,
    lam: float,
    mobile_speed_max: float = 10.0,
    region_probs: tuple[float, float, float] = (0.5, 0.3, 0.2),
    region_fractions: tuple[float, float] = (2.0 / 3.0, 1.0 / 3.0),
) -> EventSet:
    """Draw ``count`` events of ``model`` over [0, t_sim), each xi a fresh U(0, 1) draw."""
    start = t_sim * rng.random(count)  # eq. (13)
    period = dt_min + lam * np.exp(-lam * rng.random(count)) * (dt_max - dt_min)  # eq. (14)
    if model is EventModel.REGIONAL:
        region = rng.choice(3, size=count, p=np.asarray(region_probs, dtype=float))
    else:
        region = np.zeros(count, dtype=np.int64)
    fractions = np.array([1.0, *region_fractions])
    lo = np.empty((count, 2))
    hi = np.empty((count, 2))
    for r, fraction in enumerate(fractions):
        rlo, rhi = region_bounds(box, fraction)
        lo[region == r] = rlo
        hi[region == r] = rhi
    origin = lo + (hi - lo) * rng.random((count, 2))  # eq. (15), two independent draws
    velocity = np.zeros((count, 2))
    if model is EventModel.MOBILE:
        speed = rng.uniform(0.0, mobile_speed_max, count)
        heading = rng.uniform(0.0, 2.0 * math.pi, count)
        velocity = np.column_stack([speed * np.cos(heading), speed * np.sin(heading)])
    return EventSet(start, period, origin, velocity, region.astype(np.int8))


@njit(cache=True)
def _detect(times, tracks, start, period, origin, velocity, sensing_range):
    m = start.size
    r2 = sensing_range * sensing_range
    out = np.zeros(m, dtype=np.bool_)
    n = tracks.shape[1]
    for e in range(m):
        k0 = np.searchsorted(times, start[e], side="left")
        k1 = np.searchsorted(times, start[e] + period[e], side="right")
        for k in range(k0, k1):
            age = times[k] - start[e]
            ex = origin[e, 0] + velocity[e, 0] * age
            ey = origin[e, 1] + velocity[e, 1] * age
            for i in range(n):
                dx = tracks[k, i, 0] - ex
                dy = tracks[k, i, 1] - ey
                if dx * dx + dy * dy <= r2:  # NaN (drone absent) compares False
                    out[e] = True
                    break
            if out[e]:
                break
    return out


def detect_events(
    times: np.ndarray, tracks: np.ndarray, events: EventSet, sensing_range: float
) -> np.ndarray:
    """Which events some drone saw: horizontal distance <= R_s at a sample of their life.

    ``times`` (T,) ascending, ``tracks`` (T, n, 2) drone positions at those times (NaN where
    a drone was absent). Sample time must be no coarser than dT_m (SPEC section 8).
    """
    if tracks.ndim != 3 or tracks.shape[0] != times.shape[0] or tracks.shape[2] != 2:
        raise ValueError(f"tracks must be (T, n, 2) matching times {times.shape}")
    return _detect(
        np.ascontiguousarray(times, dtype=np.float64),
        tracks,
        events.start,
        events.period,
        events.origin,
        events.velocity,
        float(sensing_range),
    )


def event_detection_ratio(detected: np.ndarray, events: EventSet, t_end: float) -> float:
    """EDR: detected / all events that start before ``t_end`` (NaN if there are none)."""
    counted = events.start < t_end
    total = int(counted.sum())
    return float(detected[counted].sum() / total) if total else math.nan
