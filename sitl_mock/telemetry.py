"""Telemetry: pure message builders from an :class:`Autopilot` and a per-vehicle stream schedule.

Builders return pymavlink message objects (or None when the real autopilot would not send
the message, e.g. PX4 without a global position). The schedule decides which streams are
due at a tick; SET_MESSAGE_INTERVAL changes it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.autopilot import Autopilot
from sitl_mock.guidance import RtlPhase
from sitl_mock.kinematics import GRAVITY_M_S2
from sitl_mock.modes import Behaviour

Message = mavlink.MAVLink_message
Builder = Callable[[Autopilot, float], Message | None]

_UINT16_MAX = 0xFFFF
_INT16_MAX = 0x7FFF
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)


def _e7(deg: float) -> int:
    return round(deg * 1e7)


def _cdeg(rad: float) -> int:
    return round(math.degrees(rad) % 360.0 * 100.0) % 36000


def heartbeat(ap: Autopilot, now: float) -> Message:
    """HEARTBEAT: quadrotor, personality's autopilot id, base_mode flags, custom_mode."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | ap.rules.base_mode_flags(ap.custom_mode)
    if ap.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if ap.failsafe is not None:
        status = mavlink.MAV_STATE_CRITICAL
    else:
        status = mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, ap.rules.autopilot_type, base, ap.custom_mode, status, 3)


def sys_status(ap: Autopilot, now: float) -> Message:
    """SYS_STATUS with sensor present/enabled/health bits (GPS and PREARM_CHECK live)."""
    health = _SENSORS
    if not ap.gps_ok:
        health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
    if ap.battery.failed:
        health &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    if ap.prearm_failure(now) is not None:
        health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    enabled = _SENSORS if ap.armed else _SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    return mavlink.MAVLink_sys_status_message(
        _SENSORS, enabled, health, 250, int(ap.battery_volts() * 1000),
        int(ap.battery.current_a * 100), int(ap.battery_fraction() * 100), 0, 0, 0, 0, 0, 0)


def gps_raw_int(ap: Autopilot, now: float) -> Message:
    """GPS_RAW_INT: 3D fix with 12 satellites, or no fix under the GPS-loss fault."""
    usec = int((now - ap.boot_time) * 1e6)
    if not ap.gps_ok:
        return mavlink.MAVLink_gps_raw_int_message(
            usec, mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, _UINT16_MAX, _UINT16_MAX, 0,
            _UINT16_MAX, 0)
    lat, lon, alt = ap.geo
    vn, ve, _ = ap.kin.ground_vel
    speed = math.hypot(vn, ve)
    cog = _cdeg(math.atan2(ve, vn)) if speed > 0.2 else _cdeg(ap.kin.yaw)
    return mavlink.MAVLink_gps_raw_int_message(
        usec, mavlink.GPS_FIX_TYPE_3D_FIX, _e7(lat), _e7(lon), round(alt * 1000), 80, 120,
        round(speed * 100), cog, 12, round(alt * 1000), 500, 800, 100, 0, 0)


def global_position_int(ap: Autopilot, now: float) -> Message | None:
    """GLOBAL_POSITION_INT: fused position (absent on PX4 without a position estimate)."""
    if not ap.position_ok and not ap.rules.sends_position_without_gps:
        return None
    lat, lon, alt = ap.geo
    vn, ve, vd = ap.kin.ground_vel
    rel = alt - ap.origin[2] + ap.home_ned[2]
    return mavlink.MAVLink_global_position_int_message(
        ap.time_boot_ms(now), _e7(lat), _e7(lon), round(alt * 1000), round(rel * 1000),
        round(vn * 100), round(ve * 100), round(vd * 100), _cdeg(ap.kin.yaw))


def local_position_ned(ap: Autopilot, now: float) -> Message | None:
    """LOCAL_POSITION_NED relative to this vehicle's own EKF origin."""
    if not ap.position_ok and not ap.rules.sends_position_without_gps:
        return None
    n, e, d = (p + q for p, q in zip(ap.kin.pos, ap.noise_ned, strict=True))
    vn, ve, vd = ap.kin.ground_vel
    return mavlink.MAVLink_local_position_ned_message(ap.time_boot_ms(now), n, e, d, vn, ve, vd)


def attitude(ap: Autopilot, now: float) -> Message:
    """ATTITUDE: tilt from the commanded acceleration, yaw from the state."""
    an, ae, _ = ap.kin.acc
    cy, sy = math.cos(ap.kin.yaw), math.sin(ap.kin.yaw)
    fwd, right = an * cy + ae * sy, -an * sy + ae * cy
    pitch = -math.atan2(fwd, GRAVITY_M_S2)
    roll = math.atan2(right, GRAVITY_M_S2)
    return mavlink.MAVLink_attitude_message(ap.time_boot_ms(now), roll, pitch, ap.kin.yaw,
                                            0.0, 0.0, ap.kin.yaw_rate)


def vfr_hud(ap: Autopilot, now: float) -> Message:
    """VFR_HUD: speeds, heading, throttle and AMSL altitude."""
    vn, ve, vd = ap.kin.ground_vel
    speed = math.hypot(vn, ve)
    throttle = 0 if not ap.armed else (20 if ap.kin.on_ground else 50)
    heading = round(math.degrees(ap.kin.yaw)) % 360
    return mavlink.MAVLink_vfr_hud_message(speed, speed, heading, throttle, ap.geo[2], -vd)


def battery_status(ap: Autopilot, now: float) -> Message:
    """BATTERY_STATUS with charge state (OK/LOW/CRITICAL/EMERGENCY/FAILED)."""
    volts = [int(ap.battery_volts() * 1000)] + [_UINT16_MAX] * 9
    frac = ap.battery_fraction()
    current = ap.battery.current_a
    remaining_mah = frac * ap.battery_spec.capacity_mah
    time_left = int(remaining_mah * 3.6 / current) if current > 0.1 else 0
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, _INT16_MAX, volts,
        int(current * 100), int(ap.battery.consumed_mah), -1, int(frac * 100), time_left,
        int(ap.charge_level))


def extended_sys_state(ap: Autopilot, now: float) -> Message:
    """EXTENDED_SYS_STATE: landed state (MAVSDK's in_air and landed_state)."""
    if ap.kin.on_ground:
        landed = mavlink.MAV_LANDED_STATE_ON_GROUND
    elif ap.nav.behaviour is Behaviour.TAKEOFF or ap.nav.liftoff:
        landed = mavlink.MAV_LANDED_STATE_TAKEOFF
    elif ap.nav.behaviour is Behaviour.LAND or (
            ap.nav.behaviour is Behaviour.RTL and ap.nav.rtl_phase is RtlPhase.DESCEND):
        landed = mavlink.MAV_LANDED_STATE_LANDING
    else:
        landed = mavlink.MAV_LANDED_STATE_IN_AIR
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)


# EKF_STATUS_REPORT flags as ArduCopter SITL reports them (measured on ../shared/sitl):
# before the EKF uses GPS attitude, velocities, vertical position and constant-position
# mode (0x00a7); after, absolute and relative horizontal position too (0x033f)
_EKF_SETTLING = (mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
                 | mavlink.EKF_POS_VERT_ABS | mavlink.EKF_CONST_POS_MODE)
_EKF_USING_GPS = (mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
                  | mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS
                  | mavlink.EKF_POS_VERT_ABS | mavlink.EKF_PRED_POS_HORIZ_REL
                  | mavlink.EKF_PRED_POS_HORIZ_ABS)


def ekf_status_report(ap: Autopilot, now: float) -> Message | None:
    """EKF_STATUS_REPORT (ArduPilot only): whether the position estimate is usable."""
    if not ap.rules.reports_ekf_status:
        return None
    flags = _EKF_USING_GPS if ap.position_ok else _EKF_SETTLING
    return mavlink.MAVLink_ekf_status_report_message(flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0)


def home_position(ap: Autopilot, now: float) -> Message:
    """HOME_POSITION (geodetic and in the vehicle's local frame)."""
    n, e, d = ap.home_ned
    lat, lon, alt = ap.home_geo
    return mavlink.MAVLink_home_position_message(
        _e7(lat), _e7(lon), round(alt * 1000), n, e, d, [1.0, 0.0, 0.0, 0.0],
        0.0, 0.0, 0.0, int((now - ap.boot_time) * 1e6))


def autopilot_version(ap: Autopilot, now: float) -> Message:
    """AUTOPILOT_VERSION: capabilities (incl. the parameter encoding) and version."""
    return mavlink.MAVLink_autopilot_version_message(
        ap.rules.capabilities, ap.rules.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
        0, 0, ap.sysid)


def statustext(severity: int, text: str) -> Message:
    """STATUSTEXT (text already cut to 50 characters)."""
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace"))


BUILDERS: dict[int, Builder] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: ekf_status_report,
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
}


class TelemetrySchedule:
    """Per-vehicle stream intervals and next-due times on the fleet clock."""

    def __init__(self, default_hz: dict[int, float], now: float, phase: float = 0.0,
                 max_hz: float = 50.0) -> None:
        self._defaults = {mid: 1.0 / hz for mid, hz in default_hz.items() if hz > 0}
        self._min_interval = 1.0 / max_hz
        self.intervals: dict[int, float] = dict(self._defaults)
        self._next = {mid: now + phase * iv for mid, iv in self.intervals.items()}

    def due(self, now: float) -> list[int]:
        """Message ids due at ``now``; advances their schedule without bursting after stalls."""
        out = []
        intervals = self.intervals
        for mid, nxt in self._next.items():
            if now >= nxt:
                out.append(mid)
                iv = intervals[mid]
                nxt += iv
                self._next[mid] = nxt if nxt > now else now + iv
        return out

    def set_interval_us(self, msg_id: int, interval_us: float, now: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 stop, 0 default, > 0 interval in microseconds."""
        if msg_id not in BUILDERS or not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            self.intervals.pop(msg_id, None)
            self._next.pop(msg_id, None)
            return True
        if interval_us == 0:
            if msg_id not in self._defaults:
                self.intervals.pop(msg_id, None)
                self._next.pop(msg_id, None)
                return True
            interval = self._defaults[msg_id]
        else:
            interval = max(interval_us * 1e-6, self._min_interval)
        self.intervals[msg_id] = interval
        self._next[msg_id] = min(self._next.get(msg_id, now), now + interval)
        return True

    def interval_us(self, msg_id: int) -> int:
        """Current interval (MESSAGE_INTERVAL semantics: -1 off)."""
        iv = self.intervals.get(msg_id)
        return -1 if iv is None else round(iv * 1e6)
