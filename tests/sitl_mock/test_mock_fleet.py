"""Fleet layout, per-vehicle identity and the vectorised geodesy of the shared tick."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest
from mockharness import ORIGIN, Harness

from sitl_mock.fleet import FleetConfig, Layout, home_offsets, home_positions
from sitl_mock.kinematics import KinState
from sitl_mock.modes import Personality


def test_grid_layout_spaces_homes_by_the_spacing() -> None:
    cfg = FleetConfig(5, Personality.PX4, ORIGIN, spacing_m=10.0)
    off = home_offsets(cfg, np.random.default_rng(0))
    # ceil(sqrt(5)) = 3 columns: rows go north, columns east
    assert off.tolist() == [[0, 0], [0, 10], [0, 20], [10, 0], [10, 10]]
    homes = home_positions(cfg, np.random.default_rng(0))
    n, e, d = pymap3d.geodetic2ned(*homes[4], *ORIGIN)
    assert (float(n), float(e), float(d)) == pytest.approx((10.0, 10.0, 0.0), abs=1e-4)


def test_random_layout_is_seeded_and_inside_its_square() -> None:
    cfg = FleetConfig(
        50, Personality.ARDUCOPTER, ORIGIN, layout=Layout.RANDOM, spacing_m=4.0, seed=3
    )
    a = home_offsets(cfg, np.random.default_rng(cfg.seed))
    b = home_offsets(cfg, np.random.default_rng(cfg.seed))
    assert np.array_equal(a, b)
    assert a.min() >= 0.0 and a.max() <= 8 * 4.0
    assert len({tuple(row) for row in a.round(3)}) == 50


@pytest.mark.parametrize(
    "bad", [dict(count=0), dict(count=256), dict(spacing_m=-1.0), dict(tick_hz=0.0)]
)
def test_fleet_config_rejects_bad_values(bad: dict) -> None:
    args = dict(count=2, personality=Personality.PX4, origin=ORIGIN) | bad
    with pytest.raises(ValueError):
        FleetConfig(**args)


def test_every_vehicle_has_its_own_id_origin_and_position() -> None:
    h = Harness(Personality.PX4, count=4, spacing_m=20.0)
    h.ap(2).kin = KinState(pos=(30.0, -40.0, 0.0))  # moved on the ground
    h.advance(1.1)
    for i in range(4):
        hb = h.last("HEARTBEAT", i)
        assert hb.get_srcSystem() == i + 1
    gp = h.last("GLOBAL_POSITION_INT", 2)
    lat, lon, alt = h.ap(2).origin
    n, e, d = pymap3d.geodetic2ned(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3, lat, lon, alt)
    assert (float(n), float(e), float(d)) == pytest.approx((30.0, -40.0, 0.0), abs=0.05)
    local = h.last("LOCAL_POSITION_NED", 2)  # relative to its own EKF origin, not vehicle 0's
    assert (local.x, local.y, local.z) == pytest.approx((30.0, -40.0, 0.0), abs=1e-3)
    assert h.last("GLOBAL_POSITION_INT", 0).lat != h.last("GLOBAL_POSITION_INT", 3).lat


def test_gps_noise_perturbs_reported_positions_only() -> None:
    h = Harness(Personality.ARDUCOPTER, count=1, gps_noise_m=2.0)
    h.advance(4.0)
    xs = [m.x for m in h.telemetry[0] if m.get_type() == "LOCAL_POSITION_NED"]
    assert np.std(xs) == pytest.approx(2.0, rel=0.5)
    assert h.ap().kin.pos == (0.0, 0.0, 0.0)  # the truth did not move
