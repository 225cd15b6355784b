"""The pure kinematics step and the guidance behaviours built on it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_mock.guidance import GuidanceLimits, NavEvent, RtlPhase, enter, guide
from sitl_mock.kinematics import (
    Airframe,
    KinCommand,
    KinState,
    Motion,
    gps_noise,
    step,
    wrap_pi,
)
from sitl_mock.modes import Behaviour

DT = 0.04
FRAME = Airframe()
AIRBORNE = KinState(pos=(0.0, 0.0, -10.0), on_ground=False)


def run(
    state: KinState, cmd: KinCommand, seconds: float, frame: Airframe = FRAME, wind=(0.0, 0.0, 0.0)
) -> KinState:
    for _ in range(round(seconds / DT)):
        state = step(state, cmd, DT, frame, wind)
    return state


def test_velocity_is_tracked_with_first_order_lag_and_reaches_the_setpoint() -> None:
    settled = run(AIRBORNE, KinCommand(Motion.VELOCITY, vel=(3.0, -2.0, 0.0)), 5.0)
    assert settled.vel == pytest.approx((3.0, -2.0, 0.0), abs=1e-3)
    # a small step (acceleration limit not active) follows 1 - exp(-t / tau) exactly
    small = KinCommand(Motion.VELOCITY, vel=(0.5, 0.0, 0.0))
    t = 6 * DT
    after = run(AIRBORNE, small, t)
    assert after.vel[0] == pytest.approx(0.5 * (1 - math.exp(-t / FRAME.tau_s)), rel=1e-6)


def test_acceleration_limit_holds_every_step() -> None:
    cmd = KinCommand(Motion.VELOCITY, vel=(20.0, 0.0, -5.0))
    state = AIRBORNE
    for _ in range(50):
        new = step(state, cmd, DT, FRAME)
        dh = math.hypot(new.vel[0] - state.vel[0], new.vel[1] - state.vel[1])
        assert dh <= FRAME.accel_h * DT + 1e-9
        assert abs(new.vel[2] - state.vel[2]) <= FRAME.accel_v * DT + 1e-9
        state = new


def test_speed_limits_clamp_horizontal_and_vertical() -> None:
    frame = Airframe(max_speed_h=12.0, max_speed_up=3.0, max_speed_down=1.5)
    up = run(AIRBORNE, KinCommand(Motion.VELOCITY, vel=(30.0, 30.0, -10.0)), 20.0, frame)
    assert math.hypot(up.vel[0], up.vel[1]) == pytest.approx(12.0, abs=1e-6)
    assert up.vel[2] == pytest.approx(-3.0, abs=1e-6)
    down = run(AIRBORNE, KinCommand(Motion.VELOCITY, vel=(0.0, 0.0, 10.0)), 3.0, frame)
    assert down.vel[2] == pytest.approx(1.5, abs=1e-4)


def test_position_mode_arrives_without_overshoot() -> None:
    target = (40.0, -30.0, -10.0)
    state = AIRBORNE
    cmd = KinCommand(Motion.POSITION, pos=target, speed_h=8.0)
    overshoot = 0.0
    for _ in range(round(30.0 / DT)):
        state = step(state, cmd, DT, FRAME)
        along = (state.pos[0] * 40.0 - state.pos[1] * 30.0) / 50.0  # progress toward target
        overshoot = max(overshoot, along - 50.0)
    assert state.pos == pytest.approx(target, abs=0.05)
    assert overshoot < 0.2
    assert math.hypot(*state.vel[:2]) < 0.05


def test_ground_blocks_descent_and_horizontal_motion_until_liftoff() -> None:
    ground = KinState()
    pushed = run(ground, KinCommand(Motion.VELOCITY, vel=(5.0, 0.0, 1.0)), 2.0)
    assert pushed.on_ground and pushed.pos == (0.0, 0.0, 0.0)
    climbing = run(ground, KinCommand(Motion.VELOCITY, vel=(0.0, 0.0, -2.0)), 2.0)
    assert not climbing.on_ground and climbing.altitude_m > 1.0


def test_touchdown_stops_the_vehicle_on_the_ground() -> None:
    low = KinState(pos=(0.0, 0.0, -0.5), on_ground=False)
    landed = run(low, KinCommand(Motion.VELOCITY, vel=(0.0, 0.0, 1.0)), 3.0)
    assert landed.on_ground and landed.pos[2] == 0.0 and landed.vel == (0.0, 0.0, 0.0)


def test_motors_off_in_the_air_fall_until_impact() -> None:
    state = run(AIRBORNE, KinCommand(Motion.OFF), 0.5)
    assert state.vel[2] > 3.0  # accelerating down at g
    assert run(AIRBORNE, KinCommand(Motion.OFF), 5.0).on_ground


def test_wind_drifts_an_airborne_vehicle_and_shows_in_ground_velocity() -> None:
    hover = KinCommand(Motion.VELOCITY, vel=(0.0, 0.0, 0.0))
    drifted = run(AIRBORNE, hover, 10.0, wind=(0.0, 2.0, 0.0))
    assert drifted.pos[1] == pytest.approx(20.0, rel=0.02)
    assert drifted.ground_vel[1] == pytest.approx(2.0)


def test_yaw_turns_at_a_bounded_rate_the_short_way() -> None:
    start = KinState(pos=(0.0, 0.0, -5.0), yaw=math.radians(170), on_ground=False)
    cmd = KinCommand(Motion.VELOCITY, yaw=math.radians(-170))
    one = step(start, cmd, DT, FRAME)
    assert abs(wrap_pi(one.yaw - start.yaw)) <= FRAME.max_yaw_rate * DT + 1e-12
    assert wrap_pi(one.yaw - start.yaw) > 0  # through 180, not back through 0
    assert run(start, cmd, 2.0).yaw == pytest.approx(math.radians(-170), abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(
    vn=st.floats(-40, 40),
    ve=st.floats(-40, 40),
    vd=st.floats(-10, 10),
    alt=st.floats(0, 100),
    dt=st.floats(0.001, 0.2),
)
def test_step_never_goes_underground_or_breaks_the_accel_limit(
    vn: float, ve: float, vd: float, alt: float, dt: float
) -> None:
    state = KinState(pos=(0.0, 0.0, -alt), on_ground=alt == 0.0)
    new = step(state, KinCommand(Motion.VELOCITY, vel=(vn, ve, vd)), dt, FRAME)
    assert new.pos[2] <= 0.0
    assert math.hypot(new.vel[0] - state.vel[0], new.vel[1] - state.vel[1]) <= (
        FRAME.accel_h * dt + 1e-9
    )
    assert step(state, KinCommand(Motion.VELOCITY, vel=(vn, ve, vd)), dt, FRAME) == new  # pure


def test_gps_noise_is_reproducible_with_an_injected_generator() -> None:
    a = gps_noise(np.random.default_rng(7), 100, 2.0, 3.0)
    b = gps_noise(np.random.default_rng(7), 100, 2.0, 3.0)
    assert np.array_equal(a, b)
    assert a[:, 0].std() == pytest.approx(2.0, rel=0.3)
    assert a[:, 2].std() == pytest.approx(3.0, rel=0.3)


LIMITS = GuidanceLimits(
    cruise_m_s=5.0,
    takeoff_up_m_s=1.5,
    land_fast_m_s=1.5,
    land_slow_m_s=0.7,
    land_slow_below_m=10.0,
    rtl_alt_m=15.0,
)


def fly(nav, kin: KinState, seconds: float, home=(0.0, 0.0, 0.0)):
    events = []
    for _ in range(round(seconds / DT)):
        cmd, nav, event = guide(nav, kin, LIMITS, home)
        kin = step(kin, cmd, DT, FRAME)
        events.append(event)
    return nav, kin, events


def test_takeoff_climbs_at_takeoff_speed_and_reports_done() -> None:
    nav = enter(Behaviour.TAKEOFF, KinState(), LIMITS, takeoff_alt_m=5.0)
    nav, kin, events = fly(nav, KinState(), 2.0)
    assert max(-kin.vel[2], 0) <= LIMITS.takeoff_up_m_s + 1e-9
    nav, kin, events = fly(nav, kin, 10.0)
    assert NavEvent.TAKEOFF_DONE in events
    assert kin.altitude_m == pytest.approx(5.0, abs=0.3)


def test_land_descends_slowly_near_the_ground_and_touches_down() -> None:
    start = KinState(pos=(3.0, 4.0, -4.0), on_ground=False)
    nav = enter(Behaviour.LAND, start, LIMITS)
    nav, kin, _ = fly(nav, start, 2.0)
    assert kin.vel[2] == pytest.approx(LIMITS.land_slow_m_s, abs=0.05)
    nav, kin, _ = fly(nav, kin, 10.0)
    assert kin.on_ground and kin.pos[:2] == pytest.approx((3.0, 4.0), abs=0.05)


def test_rtl_climbs_returns_home_and_lands() -> None:
    start = KinState(pos=(60.0, -80.0, -5.0), on_ground=False)
    nav, kin = enter(Behaviour.RTL, start, LIMITS), start
    while kin.altitude_m < 14.5:
        nav, kin, _ = fly(nav, kin, DT)
    assert math.hypot(kin.pos[0] - 60.0, kin.pos[1] + 80.0) < 0.5  # climbed before leaving
    nav, kin, _ = fly(nav, kin, 90.0)
    assert nav.rtl_phase is RtlPhase.DESCEND
    assert kin.on_ground and math.hypot(kin.pos[0], kin.pos[1]) < 0.5


def test_hover_brakes_then_holds_where_it_stopped() -> None:
    moving = KinState(pos=(0.0, 0.0, -10.0), vel=(8.0, 0.0, 0.0), on_ground=False)
    nav = enter(Behaviour.HOVER, moving, LIMITS)
    nav, kin, _ = fly(nav, moving, 6.0)
    assert nav.hold is not None
    stop = kin.pos
    nav, kin, _ = fly(nav, kin, 5.0)
    assert kin.pos == pytest.approx(stop, abs=0.3)
    assert 5.0 < stop[0] < 20.0  # braking distance of 8 m/s at 4 m/s^2 plus the lag
