"""Autopilot behaviour through the MAVLink protocol layer, on a fake clock (no sockets)."""

from __future__ import annotations

import math

import pytest
from mockharness import POSITION_ONLY_MASK, Harness
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.kinematics import KinState
from sitl_mock.modes import (
    Behaviour,
    CopterMode,
    Personality,
    Px4MainMode,
    Px4SubMode,
    px4_custom_mode,
)

NAN = math.nan
GUIDED = float(CopterMode.GUIDED)
CUSTOM = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
REFUSED = {
    Personality.ARDUCOPTER: M.MAV_RESULT_FAILED,
    Personality.PX4: M.MAV_RESULT_TEMPORARILY_REJECTED,
}
HOLD = px4_custom_mode(Px4MainMode.AUTO, Px4SubMode.LOITER)
OFFBOARD = px4_custom_mode(Px4MainMode.OFFBOARD)
POSCTL = px4_custom_mode(Px4MainMode.POSCTL)


def airborne(h: Harness, alt: float = 10.0) -> None:
    """Arm and take off to ``alt`` metres the way each firmware's clients do it."""
    if h.ap().rules.personality is Personality.ARDUCOPTER:
        assert h.result(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED) == M.MAV_RESULT_ACCEPTED
        assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert h.result(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == M.MAV_RESULT_ACCEPTED
    else:
        assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert (
            h.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, h.ap().origin[2] + alt)
            == M.MAV_RESULT_ACCEPTED
        )
    h.advance(alt / 1.0 + 6.0)
    assert h.ap().kin.altitude_m == pytest.approx(alt, abs=0.35)


def guided(h: Harness) -> None:
    """Enter the mode that follows external setpoints (GUIDED / OFFBOARD)."""
    if h.ap().rules.personality is Personality.ARDUCOPTER:
        return  # already GUIDED after the ArduCopter takeoff
    h.velocity(0, 0, 0)
    assert h.result(M.MAV_CMD_DO_SET_MODE, CUSTOM, Px4MainMode.OFFBOARD) == M.MAV_RESULT_ACCEPTED


def test_heartbeat_identifies_the_personality(harness: Harness) -> None:
    harness.advance(1.1)
    hb = harness.last("HEARTBEAT")
    ap = harness.ap()
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_STANDBY
    if ap.rules.personality is Personality.PX4:
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.custom_mode == HOLD == 0x03040000
    else:
        assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.custom_mode == CopterMode.STABILIZE
        assert hb.base_mode & M.MAV_MODE_FLAG_STABILIZE_ENABLED


def test_armed_heartbeat_sets_armed_flag_and_active_state(harness: Harness) -> None:
    airborne(harness, 3.0)
    harness.advance(1.1)
    hb = harness.last("HEARTBEAT")
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_ACTIVE
    if harness.ap().rules.personality is Personality.ARDUCOPTER:
        assert hb.custom_mode == CopterMode.GUIDED and hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
    else:
        assert hb.custom_mode == HOLD  # AUTO_TAKEOFF ends in Hold
        assert hb.base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED


def test_arming_without_gps_is_refused_as_the_firmware_answers(harness: Harness) -> None:
    ap = harness.ap()
    if ap.rules.personality is Personality.ARDUCOPTER:
        harness.result(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED)
    ap.faults.gps_lost = True
    assert harness.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == REFUSED[ap.rules.personality]
    assert not ap.armed
    harness.advance(1.1)
    status = harness.last("SYS_STATUS")
    assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
    assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert harness.last("GPS_RAW_INT").fix_type < M.GPS_FIX_TYPE_3D_FIX
    ap.faults.gps_lost = False
    harness.advance(1.1)
    assert harness.last("SYS_STATUS").onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert harness.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_copter_stabilize_arms_without_gps() -> None:
    h = Harness(Personality.ARDUCOPTER)
    h.ap().faults.gps_lost = True
    assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_disarm_in_the_air_is_refused_unless_forced(harness: Harness) -> None:
    airborne(harness, 5.0)
    ap = harness.ap()
    assert harness.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == REFUSED[ap.rules.personality]
    assert ap.armed
    assert harness.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
    assert not ap.armed
    harness.advance(3.0)
    assert ap.kin.on_ground  # motors off: it fell


def test_repeated_commands_are_safe(harness: Harness) -> None:
    for _ in range(3):
        assert harness.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    for _ in range(3):
        assert harness.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    mode = harness.ap().custom_mode
    main, sub = (mode >> 16) & 0xFF, mode >> 24
    args = (
        (CUSTOM, main, sub)
        if harness.ap().rules.personality is Personality.PX4
        else (CUSTOM, float(mode))
    )
    for _ in range(3):
        assert harness.result(M.MAV_CMD_DO_SET_MODE, *args) == M.MAV_RESULT_ACCEPTED
    assert harness.ap().custom_mode == mode


def test_unknown_command_is_unsupported_and_counted(harness: Harness) -> None:
    assert harness.result(31999) == M.MAV_RESULT_UNSUPPORTED
    assert harness.result(M.MAV_CMD_DO_FLIGHTTERMINATION, 1) == M.MAV_RESULT_UNSUPPORTED
    assert harness.ap().counters.commands_unsupported == 2


def test_commands_are_filtered_by_target_system_and_component(harness: Harness) -> None:
    msg = M.MAVLink_command_long_message(
        7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    assert harness.send(msg) == []  # other system: silently ignored
    msg.target_system, msg.target_component = 1, 154  # a camera, not the autopilot
    assert harness.send(msg) == []
    assert not harness.ap().armed
    ack = harness.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, component=0)  # broadcast component
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190


def test_px4_takeoff_with_nan_params_uses_mis_takeoff_alt() -> None:
    h = Harness(Personality.PX4)
    ap = h.ap()
    ap.params.set("MIS_TAKEOFF_ALT", 4.0)
    assert h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert h.result(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
    h.advance(1.0)
    assert h.last("HEARTBEAT").custom_mode == px4_custom_mode(Px4MainMode.AUTO, Px4SubMode.TAKEOFF)
    h.advance(8.0)
    assert ap.kin.altitude_m == pytest.approx(4.0, abs=0.1)
    assert ap.custom_mode == HOLD


def test_px4_takeoff_param7_is_amsl() -> None:
    h = Harness(Personality.PX4)
    h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, h.ap().origin[2] + 7.0)
    h.advance(12.0)
    assert h.last("GLOBAL_POSITION_INT").relative_alt == pytest.approx(7000, abs=150)


def test_copter_takeoff_needs_guided_armed_and_a_finite_altitude() -> None:
    h = Harness(Personality.ARDUCOPTER)
    h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # armed in STABILIZE
    assert h.result(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    h.result(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED)
    assert h.result(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7) == M.MAV_RESULT_FAILED
    assert h.result(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 6) == M.MAV_RESULT_ACCEPTED
    h.advance(10.0)
    assert h.ap().kin.altitude_m == pytest.approx(6.0, abs=0.3)
    assert h.ap().custom_mode == CopterMode.GUIDED


def test_copter_guided_on_the_ground_ignores_setpoints_until_takeoff() -> None:
    h = Harness(Personality.ARDUCOPTER)
    h.result(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED)
    h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.advance(2.0, every=lambda: h.velocity(0, 0, -2))
    assert h.ap().kin.on_ground


def test_land_then_auto_disarm(harness: Harness) -> None:
    airborne(harness, 3.0)
    assert harness.result(M.MAV_CMD_NAV_LAND, 0, 0, 0, NAN) == M.MAV_RESULT_ACCEPTED
    harness.advance(8.0)
    ap = harness.ap()
    assert ap.kin.on_ground and not ap.armed
    assert harness.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND


def test_rtl_returns_to_home_and_disarms(harness: Harness) -> None:
    airborne(harness, 5.0)
    guided(harness)
    harness.advance(6.0, every=lambda: harness.velocity(4.0, 3.0, 0.0))
    assert math.hypot(*harness.ap().kin.pos[:2]) > 15.0
    assert harness.result(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    harness.advance(150.0)
    ap = harness.ap()
    assert ap.kin.on_ground and not ap.armed
    assert math.hypot(*ap.kin.pos[:2]) < 0.5


def test_px4_offboard_needs_a_fresh_setpoint_stream() -> None:
    h = Harness(Personality.PX4)
    airborne(h, 5.0)
    args = (CUSTOM, float(Px4MainMode.OFFBOARD), 0.0)
    assert h.result(M.MAV_CMD_DO_SET_MODE, *args) == M.MAV_RESULT_TEMPORARILY_REJECTED
    h.velocity(1, 0, 0)
    h.advance(0.6)  # the only setpoint is now older than 0.5 s
    assert h.result(M.MAV_CMD_DO_SET_MODE, *args) == M.MAV_RESULT_TEMPORARILY_REJECTED
    h.velocity(1, 0, 0)
    assert h.result(M.MAV_CMD_DO_SET_MODE, *args) == M.MAV_RESULT_ACCEPTED
    assert h.ap().custom_mode == OFFBOARD


def test_px4_offboard_loss_with_defaults_is_position_mode_sinking() -> None:
    """As real PX4 (../shared/px4, COM_OBL_RC_ACT=0, no RC): Position mode after
    COM_OF_LOSS_T, flagged as a failsafe, sinking at 0.7-0.85 m/s until it lands."""
    h = Harness(Personality.PX4)
    airborne(h, 5.0)
    guided(h)
    h.advance(3.0, every=lambda: h.velocity(2.0, 0.0, 0.0))  # 25 Hz stream
    assert h.ap().custom_mode == OFFBOARD
    h.advance(0.9)  # silence below COM_OF_LOSS_T
    assert h.ap().custom_mode == OFFBOARD
    h.advance(0.3)
    assert h.ap().custom_mode == POSCTL and h.ap().failsafe == "offboard signal lost"
    h.advance(3.0)
    assert h.last("HEARTBEAT").system_status == M.MAV_STATE_CRITICAL
    assert h.ap().kin.vel[2] == pytest.approx(0.7, abs=0.1)  # sinking (NED: down > 0)
    h.advance(10.0)
    assert h.ap().kin.on_ground


def test_px4_offboard_loss_with_hold_action_holds() -> None:
    """COM_OBL_RC_ACT=5 (what the agent sets at connect): Hold, braked, altitude kept."""
    h = Harness(Personality.PX4)
    h.ap().params.set("COM_OBL_RC_ACT", 5)
    airborne(h, 5.0)
    guided(h)
    h.advance(3.0, every=lambda: h.velocity(2.0, 0.0, 0.0))
    h.advance(1.2)
    assert h.ap().custom_mode == HOLD and h.ap().failsafe == "offboard signal lost"
    h.advance(6.0)
    assert math.hypot(*h.ap().kin.vel[:2]) < 0.1  # braked and holding
    assert h.ap().kin.altitude_m == pytest.approx(5.0, abs=0.5)
    h.advance(1.1)
    assert h.last("HEARTBEAT").system_status == M.MAV_STATE_CRITICAL


def test_copter_guided_velocity_times_out_after_three_seconds() -> None:
    h = Harness(Personality.ARDUCOPTER)
    airborne(h, 5.0)
    h.velocity(3.0, 0.0, 0.0)
    h.advance(2.9)
    ap = h.ap()
    assert ap.kin.vel[0] == pytest.approx(3.0, abs=0.05)  # still obeying after 2.9 s
    h.advance(3.0)
    assert abs(ap.kin.vel[0]) < 0.05  # stopped after the 3 s timeout ...
    assert ap.custom_mode == CopterMode.GUIDED  # ... and still in GUIDED


def test_setpoints_are_ignored_outside_guided_and_offboard(harness: Harness) -> None:
    airborne(harness, 5.0)
    ap = harness.ap()
    harness.result(M.MAV_CMD_NAV_LOITER_UNLIM)  # LOITER / Hold
    start = ap.kin.pos
    harness.advance(3.0, every=lambda: harness.velocity(3.0, 0.0, 0.0))
    assert ap.kin.pos == pytest.approx(start, abs=0.3)
    assert ap.counters.setpoints_ignored > 50


@pytest.mark.parametrize("frame", [M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED])
def test_velocity_frames(personality: Personality, frame: int) -> None:
    h = Harness(personality)
    airborne(h, 5.0)
    guided(h)
    h.ap().kin = KinState(h.ap().kin.pos, yaw=math.pi / 2, on_ground=False)  # face east
    h.advance(4.0, every=lambda: h.velocity(2.0, 0.0, 0.0, frame=frame))
    vn, ve, _ = h.ap().kin.vel
    # direction exact; speed most of the way (PX4's velocity loop settles slowly: ~90%)
    assert 1.5 < math.hypot(vn, ve) < 2.05
    if frame == M.MAV_FRAME_BODY_NED:  # forward = east when facing east
        assert math.atan2(ve, vn) == pytest.approx(math.pi / 2, abs=0.03)
    else:
        assert math.atan2(ve, vn) == pytest.approx(0.0, abs=0.03)


def test_position_targets_local_and_offset(harness: Harness) -> None:
    airborne(harness, 5.0)
    guided(harness)
    h, ap = harness, harness.ap()

    def target(frame: int, x: float, y: float, z: float) -> None:
        h.send(
            M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, frame, POSITION_ONLY_MASK, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )

    h.advance(15.0, every=lambda: target(M.MAV_FRAME_LOCAL_NED, 20.0, -10.0, -8.0))
    assert ap.kin.pos == pytest.approx((20.0, -10.0, -8.0), abs=0.2)
    target(M.MAV_FRAME_LOCAL_OFFSET_NED, 0.0, 10.0, 0.0)  # an offset from "here"
    assert ap.nav.target == pytest.approx((20.0, 0.0, -8.0), abs=0.2)


def test_global_int_setpoint_goes_to_the_geodetic_target(harness: Harness) -> None:
    airborne(harness, 5.0)
    guided(harness)
    ap = harness.ap()
    lat, lon, _ = ap.origin
    mask = POSITION_ONLY_MASK

    def send() -> None:
        harness.send(
            M.MAVLink_set_position_target_global_int_message(
                0,
                1,
                1,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mask,
                int((lat + 2e-4) * 1e7),
                int(lon * 1e7),
                12.0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    harness.advance(20.0, every=send)
    assert ap.kin.pos[0] == pytest.approx(22.26, abs=0.3)  # 2e-4 deg of latitude ~ 22.3 m
    assert ap.kin.altitude_m == pytest.approx(12.0, abs=0.2)


def test_nan_and_unknown_frames_in_setpoints_are_dropped(harness: Harness) -> None:
    airborne(harness, 5.0)
    guided(harness)
    ap = harness.ap()
    before, nav = ap.counters.setpoints_ignored, ap.nav
    harness.velocity(NAN, 0, 0)
    harness.velocity(1, 0, 0, frame=M.MAV_FRAME_MISSION)
    assert ap.counters.setpoints_ignored == before + 2
    assert ap.nav == nav  # nothing of either setpoint was applied


def test_do_reposition_command_int_flies_to_the_point(harness: Harness) -> None:
    airborne(harness, 5.0)
    ap = harness.ap()
    lat, lon, _ = ap.origin
    msg = M.MAVLink_command_int_message(
        1,
        1,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        M.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1,
        M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE,
        0,
        NAN,
        int(lat * 1e7),
        int((lon + 3e-4) * 1e7),
        8.0,
    )
    ack = next(r for r in harness.send(msg) if r.get_type() == "COMMAND_ACK")
    assert ack.result == M.MAV_RESULT_ACCEPTED
    harness.advance(25.0)
    assert ap.kin.pos[1] == pytest.approx(22.6, abs=0.5)  # 3e-4 deg lon at 47.4 N ~ 22.6 m
    assert ap.kin.altitude_m == pytest.approx(8.0, abs=0.3)


def test_message_interval_changes_the_stream_rate(harness: Harness) -> None:
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert harness.result(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 100_000) == M.MAV_RESULT_ACCEPTED
    harness.advance(4.0)
    n = sum(1 for m in harness.telemetry[0] if m.get_type() == "GLOBAL_POSITION_INT")
    assert 36 <= n <= 44  # 10 Hz
    assert harness.result(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1) == M.MAV_RESULT_ACCEPTED
    harness.telemetry[0].clear()
    harness.advance(2.0)
    assert not any(m.get_type() == "GLOBAL_POSITION_INT" for m in harness.telemetry[0])
    assert harness.result(M.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 1000) == M.MAV_RESULT_DENIED
    replies = harness.send(
        M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, gpi, 0, 0, 0, 0, 0, 0
        )
    )
    assert [r.interval_us for r in replies if r.get_type() == "MESSAGE_INTERVAL"] == [-1]


@pytest.mark.parametrize(
    "msg_id,msg_type",
    [
        (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION"),
        (M.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
    ],
)
def test_request_message(harness: Harness, msg_id: int, msg_type: str) -> None:
    replies = harness.send(
        M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, NAN, NAN, NAN, NAN, NAN, NAN
        )
    )
    assert [r.get_type() for r in replies][:2] == ["COMMAND_ACK", msg_type]
    assert replies[0].result == M.MAV_RESULT_ACCEPTED
    if msg_type == "HOME_POSITION":
        home = replies[1]
        assert home.latitude == round(harness.ap().origin[0] * 1e7)
        assert home.altitude == round(harness.ap().origin[2] * 1000)
    else:
        encoding = (
            M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            if harness.ap().rules.personality is Personality.PX4
            else M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        )
        assert replies[1].capabilities & encoding
        assert replies[1].capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_battery_drains_with_flight_and_reports_levels(harness: Harness) -> None:
    ap = harness.ap()
    harness.advance(2.0)
    idle = ap.battery.consumed_mah
    airborne(harness, 5.0)
    before = ap.battery.consumed_mah
    harness.advance(10.0)
    assert (ap.battery.consumed_mah - before) / 10.0 > 10 * idle / 2.0  # flying drains faster
    harness.fleet.vehicles[0].ap.battery = type(ap.battery)(consumed_mah=0.96 * 5000.0)
    harness.advance(1.5)
    bs = harness.last("BATTERY_STATUS")
    assert bs.charge_state >= M.MAV_BATTERY_CHARGE_STATE_LOW
    assert bs.battery_remaining <= 4
    texts = [m.text for m in harness.telemetry[0] if m.get_type() == "STATUSTEXT"]
    assert any("Battery" in t for t in texts)


def test_battery_critical_failsafe_action_like_ardupilot() -> None:
    h = Harness(Personality.ARDUCOPTER)
    airborne(h, 5.0)
    ap = h.ap()
    ap.params.set("BATT_FS_CRT_ACT", 2)  # RTL
    ap.battery = type(ap.battery)(consumed_mah=0.995 * 5000.0)
    h.advance(0.2)
    assert ap.custom_mode == CopterMode.RTL and ap.failsafe is not None


def test_gps_loss_in_flight_lands(harness: Harness) -> None:
    airborne(harness, 5.0)
    harness.ap().faults.gps_lost = True
    harness.advance(0.2)
    assert harness.ap().behaviour is Behaviour.LAND
    harness.advance(15.0)
    assert harness.ap().kin.on_ground and not harness.ap().armed


def test_ping_and_timesync_are_answered(harness: Harness) -> None:
    pong = harness.send(M.MAVLink_ping_message(123456, 7, 0, 0))
    assert [(p.time_usec, p.seq, p.target_system) for p in pong] == [(123456, 7, 255)]
    ts = harness.send(M.MAVLink_timesync_message(0, 42))
    assert ts[0].ts1 == 42 and ts[0].tc1 > 0


def test_landed_state_follows_the_flight(harness: Harness) -> None:
    def landed() -> int:
        harness.telemetry[0].clear()
        harness.advance(1.1)
        return harness.last("EXTENDED_SYS_STATE").landed_state

    assert landed() == M.MAV_LANDED_STATE_ON_GROUND
    airborne(harness, 4.0)
    assert landed() == M.MAV_LANDED_STATE_IN_AIR  # takeoff finished, hovering
    harness.result(M.MAV_CMD_NAV_LAND, 0, 0, 0, NAN)
    assert landed() == M.MAV_LANDED_STATE_LANDING
    harness.advance(10.0)
    assert landed() == M.MAV_LANDED_STATE_ON_GROUND


def test_copter_reports_takeoff_while_climbing() -> None:
    h = Harness(Personality.ARDUCOPTER)
    h.result(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED)
    h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.result(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20)
    h.advance(2.1)
    assert h.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_TAKEOFF
