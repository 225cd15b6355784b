"""What sitl_mock learned from the real autopilots (ArduCopter SITL and PX4 SIH in
../shared, measured there): the same behaviour is pinned against the real ones by
tests/sitl. Socket-free, on the harness's fake clock."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mockharness import Harness
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.kinematics import KinCommand, KinState, Motion, step
from sitl_mock.modes import CopterMode, Personality, Px4MainMode, Px4SubMode, px4_custom_mode
from sitl_mock.params import ParamStore
from sitl_mock.px4 import Px4Rules
from swarmctl.agent.settings import AgentSettings

CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
NAN = math.nan
HOLD = px4_custom_mode(Px4MainMode.AUTO, Px4SubMode.LOITER)
OFFBOARD = px4_custom_mode(Px4MainMode.OFFBOARD)
PREARM = M.MAV_SYS_STATUS_PREARM_CHECK
GAIN = AgentSettings().orbit_gain  # the agent's orbit tracking gain (1/s)


def texts(h: Harness) -> list[str]:
    return [m.text for m in h.telemetry[0] if m.get_type() == "STATUSTEXT"]


def arm(h: Harness) -> tuple[int, list[str]]:
    """COMPONENT_ARM_DISARM: its result and the STATUSTEXTs that came with the answer."""
    replies = h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                    1, 0, 0, 0, 0, 0, 0))
    ack = next(r for r in replies if r.get_type() == "COMMAND_ACK")
    return ack.result, [r.text for r in replies if r.get_type() == "STATUSTEXT"]


def prearm_ok(h: Harness) -> bool:
    return bool(h.last("SYS_STATUS").onboard_control_sensors_health & PREARM)


def test_arducopter_refuses_guided_arm_until_its_ekf_uses_gps() -> None:
    """Real ArduCopter: GPS fix and home long before the EKF uses GPS; GUIDED is accepted
    while disarmed without a position; the arm is refused with FAILED and "Arm: Need
    Position Estimate"; the SYS_STATUS pre-arm bit is for the current mode, so it is set
    in STABILIZE before GUIDED could arm; EKF_STATUS_REPORT tells the two apart."""
    h = Harness(Personality.ARDUCOPTER, ekf_settle_s=8.0)
    h.advance(2.0)
    assert h.last("GPS_RAW_INT").fix_type >= M.GPS_FIX_TYPE_3D_FIX
    assert prearm_ok(h)  # STABILIZE needs no position
    ekf = h.last("EKF_STATUS_REPORT").flags
    assert ekf & M.EKF_CONST_POS_MODE and not ekf & M.EKF_POS_HORIZ_ABS
    assert h.result(M.MAV_CMD_DO_SET_MODE, CUSTOM, CopterMode.GUIDED) == M.MAV_RESULT_ACCEPTED
    assert h.ap().custom_mode == CopterMode.GUIDED
    assert arm(h) == (M.MAV_RESULT_FAILED, ["Arm: Need Position Estimate"])
    h.advance(1.5)
    assert not prearm_ok(h)  # now computed for GUIDED
    h.advance(5.0)  # past the settling time
    assert "EKF3 IMU0 is using GPS" in texts(h)
    ekf = h.last("EKF_STATUS_REPORT").flags
    assert ekf & M.EKF_POS_HORIZ_ABS and not ekf & M.EKF_CONST_POS_MODE
    assert prearm_ok(h)
    assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_px4_has_no_position_and_cannot_arm_while_its_ekf_settles() -> None:
    h = Harness(Personality.PX4, ekf_settle_s=3.0)
    h.advance(2.0)
    assert not any(m.get_type() == "GLOBAL_POSITION_INT" for m in h.telemetry[0])
    assert not prearm_ok(h)
    assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    h.advance(1.5)
    assert h.last("GLOBAL_POSITION_INT") is not None and prearm_ok(h)
    assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_px4_after_landing_is_back_in_offboard_and_cannot_arm_there() -> None:
    """Real PX4: on disarm after an OFFBOARD flight it returns to OFFBOARD (its last
    user mode); with no offboard signal the pre-flight checks fail and arming is refused
    until another mode (Hold) is chosen."""
    h = Harness(Personality.PX4)
    assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    alt = h.ap().origin[2] + 5.0
    assert h.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, alt) == 0
    h.advance(10.0)
    h.velocity(0, 0, 0)
    assert h.result(M.MAV_CMD_DO_SET_MODE, CUSTOM, Px4MainMode.OFFBOARD) == 0
    h.advance(1.0, every=lambda: h.velocity(0, 0, 0))
    assert h.result(M.MAV_CMD_NAV_LAND) == 0
    h.advance(20.0)
    assert not h.ap().armed and h.ap().custom_mode == OFFBOARD
    h.advance(1.5)
    assert not prearm_ok(h)
    assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert h.result(M.MAV_CMD_DO_SET_MODE, CUSTOM, Px4MainMode.AUTO, Px4SubMode.LOITER) == 0
    h.advance(1.5)
    assert prearm_ok(h)
    assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def px4_airframe():
    rules = Px4Rules()
    return rules.airframe(ParamStore(rules.param_defs(1), rules.param_encoding))


def test_px4_velocity_loop_is_slow_as_on_real_px4() -> None:
    """A 5 m/s velocity step as real PX4 flies it on SIH (../shared/px4, measured:
    3.0 m/s after 1 s, 3.85 after 3 s, ~4.5 plateau after 9 s)."""
    dt, k, speed = 0.04, KinState(pos=(0.0, 0.0, -15.0), on_ground=False), {}
    for i in range(1, round(10 / dt) + 1):
        k = step(k, KinCommand(Motion.VELOCITY, vel=(5.0, 0.0, 0.0)), dt, px4_airframe())
        speed[round(i * dt, 2)] = k.vel[0]
    assert speed[1.0] == pytest.approx(3.0, abs=0.3)
    assert speed[3.0] == pytest.approx(3.85, abs=0.3)
    assert speed[9.0] == pytest.approx(4.5, abs=0.15)


def fly_orbit(feed_forward: bool, radius: float = 15.0, speed: float = 4.95) -> tuple[float, float]:
    """(radius, mean speed) flown on a velocity turning at speed/radius, after 30 s."""
    dt, w, af = 0.04, speed / radius, px4_airframe()
    k, pts = KinState(pos=(0.0, radius, -15.0), vel=(speed, 0.0, 0.0), on_ground=False), []
    for i in range(round(60 / dt)):
        th = w * i * dt
        vel = (speed * math.cos(th), -speed * math.sin(th), 0.0)  # NED
        if feed_forward:  # the agent's orbit tracking: reference + gain * position error
            ref = (radius * math.sin(th), radius * math.cos(th))
            vel = (vel[0] + GAIN * (ref[0] - k.pos[0]), vel[1] + GAIN * (ref[1] - k.pos[1]), 0.0)
            acc = (-speed * w * math.sin(th), -speed * w * math.cos(th), 0.0)
            cmd = KinCommand(Motion.VELOCITY, vel=vel, acc_ff=acc)
        else:
            cmd = KinCommand(Motion.VELOCITY, vel=vel)
        k = step(k, cmd, dt, af)
        if i * dt > 30:
            pts.append((k.pos[0], k.pos[1], math.hypot(k.vel[0], k.vel[1])))
    p = np.array(pts)
    a = np.c_[2 * p[:, 0], 2 * p[:, 1], np.ones(len(p))]
    c = np.linalg.lstsq(a, p[:, 0] ** 2 + p[:, 1] ** 2, rcond=None)[0]
    return math.sqrt(c[2] + c[0] ** 2 + c[1] ** 2), float(p[:, 2].mean())


def test_px4_flies_a_turning_velocity_small_and_slow_as_real_px4() -> None:
    """Real PX4 on SIH flew a 4.95 m/s velocity turning at 0.33 rad/s on a 9-11.4 m
    circle at 3.6-3.7 m/s (15 m commanded): the mock too; with the agent's orbit tracking
    (position-corrected velocity, centripetal feed-forward) it flies the circle within the
    10% the SITL tests ask of real PX4 (the mock is a little more sluggish: ~5% small)."""
    r, v = fly_orbit(feed_forward=False)
    assert 9.0 < r < 12.0 and 3.2 < v < 4.0
    r, v = fly_orbit(feed_forward=True)
    assert r == pytest.approx(15.0, rel=0.1) and v == pytest.approx(4.95, rel=0.1)


def test_acceleration_feed_forward_is_decoded_with_a_velocity() -> None:
    h = Harness(Personality.PX4)
    h.ap().kin = KinState(pos=(0.0, 0.0, -10.0), on_ground=False)
    h.ap().armed, h.ap().custom_mode = True, OFFBOARD
    h.ap().nav = h.ap().nav.__class__(h.ap().behaviour)
    mask = (
        M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    )  # position given as NaN (MAVSDK's velocity + acceleration): uncontrolled on PX4
    h.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, NAN, NAN, NAN, 1.0, 2.0, 0.0, 0.5, -0.25, 0.0, 0, 0
    ))  # fmt: skip
    nav = h.ap().nav
    assert nav.velocity == (1.0, 2.0, 0.0) and nav.accel == (0.5, -0.25, 0.0)
    assert nav.target is None
