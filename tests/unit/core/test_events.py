"""Event models (eqs. 13-15), detection and EDR."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from swarmctl.core.events import (
    EventModel,
    EventSet,
    detect_events,
    event_detection_ratio,
    generate_events,
    region_bounds,
)
from swarmctl.core.params import FieldBox

BOX = FieldBox(0.0, 0.0, 1500.0, 1500.0)


def draw(model, count=5000, seed=1, lam=1.0, probs=(0.5, 0.3, 0.2)):
    rng = np.random.default_rng(seed)
    return generate_events(rng, model, count, 1000.0, BOX, 5.0, 30.0, lam, 10.0, probs)


@pytest.mark.parametrize("lam", [1.0, 0.5, 0.1])
def test_periods_follow_eq14_bounds(lam):
    ev = draw(EventModel.STATIC, lam=lam)
    lo = 5.0 + lam * math.exp(-lam) * 25.0
    hi = 5.0 + lam * 25.0
    assert ev.period.min() >= lo - 1e-9 and ev.period.max() <= hi + 1e-9
    assert ev.period.min() < lo + 0.5 and ev.period.max() > hi - 0.5  # the range is used
    # xi -> period is monotone, so the period's mean is the mean of the transform
    expected_mean = 5.0 + (1 - math.exp(-lam)) * 25.0
    assert ev.period.mean() == pytest.approx(expected_mean, rel=0.02)


def test_starts_and_static_places_are_uniform():
    ev = draw(EventModel.STATIC)
    assert ev.start.min() >= 0 and ev.start.max() < 1000.0
    assert stats.kstest(ev.start / 1000.0, "uniform").pvalue > 0.001
    for axis in range(2):
        assert stats.kstest(ev.origin[:, axis] / 1500.0, "uniform").pvalue > 0.001
    assert not ev.velocity.any() and not ev.region.any()


def test_mobile_events_have_speeds_within_0_to_10_and_any_heading():
    ev = draw(EventModel.MOBILE)
    speed = np.linalg.norm(ev.velocity, axis=1)
    assert speed.min() >= 0 and speed.max() <= 10.0
    assert stats.kstest(speed / 10.0, "uniform").pvalue > 0.001
    heading = np.mod(np.arctan2(ev.velocity[:, 1], ev.velocity[:, 0]), 2 * math.pi)
    assert stats.kstest(heading / (2 * math.pi), "uniform").pvalue > 0.001


def test_static_and_mobile_share_times_and_places_for_one_seed():
    a, b = draw(EventModel.STATIC), draw(EventModel.MOBILE)
    assert np.array_equal(a.start, b.start) and np.array_equal(a.origin, b.origin)


def test_regional_shares_match_alpha_beta_gamma():
    ev = draw(EventModel.REGIONAL, count=20000, seed=7)
    counts = np.bincount(ev.region, minlength=3)
    chi2 = stats.chisquare(counts, 20000 * np.array([0.5, 0.3, 0.2]))
    assert chi2.pvalue > 0.001
    for r, fraction in enumerate((1.0, 2 / 3, 1 / 3)):
        lo, hi = region_bounds(BOX, fraction)
        inside = ev.origin[ev.region == r]
        assert (inside >= lo).all() and (inside <= hi).all()
    # consequence the paper describes: the centre is busier than the rim
    c_lo, c_hi = region_bounds(BOX, 1 / 3)
    in_c = ((ev.origin >= c_lo) & (ev.origin <= c_hi)).all(axis=1).mean()
    assert in_c == pytest.approx(0.2 + 0.3 / 4 + 0.5 / 9, abs=0.015)


def test_uniform_regional_mix_is_the_static_field():
    ev = draw(EventModel.REGIONAL, probs=(1.0, 0.0, 0.0))
    assert (ev.region == 0).all()


def single(start, period, origin, velocity=(0.0, 0.0)):
    return EventSet(
        np.array([start]),
        np.array([period]),
        np.array([origin], float),
        np.array([velocity], float),
        np.zeros(1, np.int8),
    )


def test_detection_needs_a_drone_within_range_during_the_event():
    times = np.arange(5.0)
    tracks = np.zeros((5, 1, 2))
    tracks[:, 0, 0] = np.arange(5.0) * 100  # one drone flying east at 100 m/s
    r_s = 30.0
    assert detect_events(times, tracks, single(1.5, 1.0, (210.0, 0.0)), r_s)[0]  # t = 2
    assert not detect_events(times, tracks, single(2.2, 0.5, (210.0, 0.0)), r_s)[0]  # ended
    assert not detect_events(times, tracks, single(0.0, 5.0, (210.0, 40.0)), r_s)[0]  # too far
    # a mobile event walks into range: at t = 4 it is at (400, 20), 20 m from the drone
    assert detect_events(times, tracks, single(0.0, 5.0, (400.0, 220.0), (0.0, -50.0)), r_s)[0]


def test_absent_drones_detect_nothing_and_edr_counts_events():
    times = np.arange(3.0)
    tracks = np.full((3, 1, 2), np.nan)
    ev = single(0.0, 3.0, (0.0, 0.0))
    detected = detect_events(times, tracks, ev, 100.0)
    assert not detected[0]
    assert event_detection_ratio(
        np.array([True, False, True, True]),
        EventSet(np.array([1.0, 2.0, 3.0, 5000.0]), *[None] * 4),
        1000.0,
    ) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="tracks"):
        detect_events(times, np.zeros((2, 1, 2)), ev, 10.0)


class ScriptedRng:
    """A generator stand-in that hands out chosen xi values, to check eqs. 13-15 by hand."""

    def __init__(self, *draws):
        self.draws = [np.asarray(d, dtype=float) for d in draws]

    def random(self, size):
        return self.draws.pop(0).reshape(size)


def test_eqs_13_to_15_by_hand():
    xi_start, xi_period, xi_place = [0.25, 0.9], [0.0, 1.0], [[0.1, 0.8], [0.5, 0.5]]
    ev = generate_events(
        ScriptedRng(xi_start, xi_period, xi_place),
        EventModel.STATIC,
        2,
        1000.0,
        BOX,
        5.0,
        30.0,
        1.0,
    )
    np.testing.assert_allclose(ev.start, [250.0, 900.0])  # T_sim * xi
    np.testing.assert_allclose(ev.period, [30.0, 5.0 + math.exp(-1.0) * 25.0])
    np.testing.assert_allclose(ev.origin, [[150.0, 1200.0], [750.0, 750.0]])
