"""Each autopilot's profile (swarmctl.vehicle.autopilots): chosen from the heartbeat, its
numbers MAVLink's own, its take-off and failsafe as each firmware takes them."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from swarmctl.vehicle.autopilots import PROFILES, ardupilot, for_heartbeat, profile, px4
from swarmctl.vehicle.autopilots.base import ParamType
from swarmctl.vehicle.settings import LinkOptions
from swarmctl.vehicle.types import Autopilot, FlightMode, LossHold, NotReady


def test_the_heartbeat_picks_the_profile_and_an_unknown_autopilot_has_none():
    assert for_heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA) is ardupilot.PROFILE
    assert for_heartbeat(M.MAV_AUTOPILOT_PX4) is px4.PROFILE
    assert for_heartbeat(M.MAV_AUTOPILOT_GENERIC) is None
    assert set(PROFILES) == {Autopilot.ARDUPILOT, Autopilot.PX4}
    assert profile(Autopilot.PX4) is px4.PROFILE


def test_the_numbers_written_here_are_mavlinks():
    assert ardupilot.EKF_STATUS_REPORT == M.MAVLINK_MSG_ID_EKF_STATUS_REPORT
    assert ardupilot.EKF_POS_HORIZ_ABS == M.EKF_POS_HORIZ_ABS
    assert ardupilot.EKF_CONST_POS_MODE == M.EKF_CONST_POS_MODE
    assert (ParamType.INT32, ParamType.REAL32) == (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32)


def test_every_profile_asks_for_each_mode_the_link_needs_and_reads_it_back():
    for p in PROFILES.values():
        for mode in (FlightMode.GUIDED, FlightMode.HOLD, FlightMode.LAND, FlightMode.RTL):
            assert p.decode_mode(p.request(mode)) is mode, (p.title, mode)


def test_arducopter_takes_off_in_guided_to_a_height_above_home():
    params = ardupilot.PROFILE.takeoff_params(20.0, ground_amsl_m=None)
    assert len(params) == 7 and params[6] == 20.0 and math.isnan(params[3])
    assert ardupilot.PROFILE.arm_mode is FlightMode.GUIDED


def test_px4_takes_off_to_an_altitude_above_sea_level_from_where_it_stands():
    params = px4.PROFILE.takeoff_params(20.0, ground_amsl_m=510.5)
    assert len(params) == 7 and params[6] == 530.5
    with pytest.raises(NotReady, match="no position"):
        px4.PROFILE.takeoff_params(20.0, ground_amsl_m=None)
    assert px4.PROFILE.arm_mode is None and px4.PROFILE.stream_before_guided_s == 0.5


def test_only_arducopters_estimator_is_read_before_arming():
    copter = ardupilot.PROFILE
    assert copter.position_estimate(M.EKF_POS_HORIZ_ABS)
    assert not copter.position_estimate(M.EKF_POS_HORIZ_ABS | M.EKF_CONST_POS_MODE)
    assert not copter.position_estimate(0) and not copter.position_estimate(None)
    assert px4.PROFILE.position_estimate(None)


def test_only_px4_strands_itself_disarmed_in_offboard():
    assert px4.PROFILE.stranded(armed=False, mode=FlightMode.GUIDED, streaming=False)
    assert not px4.PROFILE.stranded(armed=False, mode=FlightMode.GUIDED, streaming=True)
    assert not px4.PROFILE.stranded(armed=True, mode=FlightMode.GUIDED, streaming=False)
    assert not px4.PROFILE.stranded(armed=False, mode=FlightMode.HOLD, streaming=False)
    assert not ardupilot.PROFILE.stranded(armed=False, mode=FlightMode.GUIDED, streaming=False)


def test_the_failsafe_parameters_carry_the_configured_timeouts():
    options = LinkOptions(guided_timeout_s=0.7, offboard_loss_timeout_s=0.9,
                          px4_hold_accel_m_s2=6.0, px4_hold_jerk_m_s3=9.0)  # fmt: skip
    (guid,) = ardupilot.PROFILE.failsafe_params(options)
    assert (guid.name, guid.value, guid.ptype) == ("GUID_TIMEOUT", 0.7, ParamType.REAL32)
    loss, action, accel, jerk = px4.PROFILE.failsafe_params(options)
    assert (loss.name, loss.value) == ("COM_OF_LOSS_T", 0.9)
    assert (action.name, action.value, action.ptype) == ("COM_OBL_RC_ACT", 5, ParamType.INT32)
    assert (accel.name, accel.value, jerk.name, jerk.value) == (
        "MPC_ACC_HOR", 6.0, "MPC_JERK_AUTO", 9.0)  # Hold's braking
    assert px4.PROFILE.loss_hold(options) == LossHold(FlightMode.HOLD, 0.9)
    assert ardupilot.PROFILE.loss_hold(options) is None  # GUIDED only stops
    assert px4.PROFILE.bytewise_params and not ardupilot.PROFILE.bytewise_params
