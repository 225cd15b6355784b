"""Incoming MAVLink -> autopilot calls -> replies; pure functions, no sockets, no clock.

:func:`handle_message` dispatches on the message id through a table. Addressed messages
are filtered by target system (own id or broadcast 0) and target component (autopilot 1
or broadcast 0). Setpoint decoding honours type_mask and coordinate frame the way
ArduCopter and PX4 do.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.autopilot import Autopilot
from sitl_mock.commands import Command, run_command
from sitl_mock.kinematics import KinState, Vec3, wrap_pi
from sitl_mock.modes import Personality
from sitl_mock.telemetry import Message, TelemetrySchedule

COMP_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
_T = mavlink
_POS_IGNORE = (_T.POSITION_TARGET_TYPEMASK_X_IGNORE | _T.POSITION_TARGET_TYPEMASK_Y_IGNORE
               | _T.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VEL_IGNORE = (_T.POSITION_TARGET_TYPEMASK_VX_IGNORE | _T.POSITION_TARGET_TYPEMASK_VY_IGNORE
               | _T.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_ACC_IGNORE = (_T.POSITION_TARGET_TYPEMASK_AX_IGNORE | _T.POSITION_TARGET_TYPEMASK_AY_IGNORE
               | _T.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_BODY_FRAMES = frozenset({_T.MAV_FRAME_BODY_NED, _T.MAV_FRAME_BODY_OFFSET_NED})
_LOCAL_FRAMES = frozenset({_T.MAV_FRAME_LOCAL_NED, _T.MAV_FRAME_LOCAL_OFFSET_NED}) | _BODY_FRAMES
_GLOBAL_AMSL = frozenset({_T.MAV_FRAME_GLOBAL, _T.MAV_FRAME_GLOBAL_INT})
_GLOBAL_REL = frozenset({_T.MAV_FRAME_GLOBAL_RELATIVE_ALT, _T.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                         _T.MAV_FRAME_GLOBAL_TERRAIN_ALT, _T.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A decoded position/velocity target in the vehicle's local NED frame."""

    pos: Vec3 | None = None
    vel: Vec3 | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    acc: Vec3 | None = None  # feed-forward with a velocity setpoint


def for_me(ap: Autopilot, target_system: int, target_component: int) -> bool:
    """Is a message addressed to this autopilot (or broadcast)?"""
    return target_system in (0, ap.sysid) and target_component in (0, COMP_ID)


def _rotate_yaw(v: Vec3, yaw: float) -> Vec3:
    c, s = math.cos(yaw), math.sin(yaw)
    return (v[0] * c - v[1] * s, v[0] * s + v[1] * c, v[2])


def _finite3(v: Vec3) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


def _yaw_fields(mask: int, yaw: float, yaw_rate: float, relative_to: float | None) -> tuple[
        float | None, float | None]:
    out_yaw = out_rate = None
    if not mask & _T.POSITION_TARGET_TYPEMASK_YAW_IGNORE and math.isfinite(yaw):
        out_yaw = wrap_pi(yaw + relative_to) if relative_to is not None else yaw
    if not mask & _T.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE and math.isfinite(yaw_rate):
        out_rate = yaw_rate
    return out_yaw, out_rate


def _usage(mask: int) -> tuple[bool, bool, bool]:
    # A group counts as ignored only when all three of its bits are set (ArduPilot rule).
    return ((mask & _POS_IGNORE) != _POS_IGNORE, (mask & _VEL_IGNORE) != _VEL_IGNORE,
            (mask & _ACC_IGNORE) != _ACC_IGNORE)


def _all_nan(v: Vec3) -> bool:
    return all(math.isnan(x) for x in v)


def decode_local_setpoint(m: Message, kin: KinState, nan_is_unset: bool = False) -> Setpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED -> Setpoint; None when unusable (frame, NaN, accel-only).

    ``nan_is_unset`` (PX4): a group given as NaN counts as not given (PX4 leaves it
    uncontrolled; MAVSDK sends a NaN position with velocity and acceleration).
    """
    frame, mask = m.coordinate_frame, m.type_mask
    use_pos, use_vel, use_acc = _usage(mask)
    if nan_is_unset:
        use_pos = use_pos and not _all_nan((m.x, m.y, m.z))
        use_acc = use_acc and not _all_nan((m.afx, m.afy, m.afz))
    if frame not in _LOCAL_FRAMES or (use_acc and not (use_pos or use_vel)):
        return None
    body = frame in _BODY_FRAMES
    pos = vel = None
    if use_pos:
        p = (m.x, m.y, m.z)
        if not _finite3(p):
            return None
        if frame == _T.MAV_FRAME_LOCAL_NED:
            pos = p
        else:
            off = _rotate_yaw(p, kin.yaw) if body else p
            pos = (kin.pos[0] + off[0], kin.pos[1] + off[1], kin.pos[2] + off[2])
    elif use_vel:
        v = (m.vx, m.vy, m.vz)
        if not _finite3(v):
            return None
        vel = _rotate_yaw(v, kin.yaw) if body else v
    acc = None
    if vel is not None and use_acc and not mask & _T.POSITION_TARGET_TYPEMASK_FORCE_SET:
        a = (m.afx, m.afy, m.afz)
        if not _finite3(a):
            return None
        acc = _rotate_yaw(a, kin.yaw) if body else a
    yaw, rate = _yaw_fields(mask, m.yaw, m.yaw_rate, kin.yaw if body else None)
    if pos is None and vel is None and yaw is None and rate is None:
        return None
    return Setpoint(pos, vel, yaw, rate, acc)


def decode_global_setpoint(m: Message, ap: Autopilot) -> Setpoint | None:
    """SET_POSITION_TARGET_GLOBAL_INT -> Setpoint in the vehicle's NED frame (pymap3d)."""
    frame, mask = m.coordinate_frame, m.type_mask
    use_pos, use_vel, use_acc = _usage(mask)
    if frame not in _GLOBAL_AMSL | _GLOBAL_REL or (use_acc and not (use_pos or use_vel)):
        return None
    pos = vel = None
    if use_pos:
        if not math.isfinite(m.alt):
            return None
        alt = m.alt + (ap.origin[2] - ap.home_ned[2] if frame in _GLOBAL_REL else 0.0)
        n, e, d = pymap3d.geodetic2ned(m.lat_int * 1e-7, m.lon_int * 1e-7, alt, *ap.origin)
        pos = (float(n), float(e), float(d))
    elif use_vel:
        vel = (m.vx, m.vy, m.vz)
        if not _finite3(vel):
            return None
    yaw, rate = _yaw_fields(mask, m.yaw, m.yaw_rate, None)
    if pos is None and vel is None and yaw is None and rate is None:
        return None
    return Setpoint(pos, vel, yaw, rate)


Replies = list[Message]
_Handler = Callable[[Autopilot, TelemetrySchedule, Message, float], Replies]


def _heartbeat(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if m.type == _T.MAV_TYPE_GCS:
        ap.gcs_sysid = m.get_srcSystem()
    return []


def _ack(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float,
         cmd: Command) -> Replies:
    if not for_me(ap, m.target_system, m.target_component):
        ap.counters.rx_ignored += 1
        return []
    result, extra = run_command(ap, sched, cmd, now)
    ack = _T.MAVLink_command_ack_message(cmd.command, result, 0, 0, m.get_srcSystem(),
                                         m.get_srcComponent())
    return [ack, *extra]


def _command_long(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    return _ack(ap, sched, m, now, Command.from_long(m))


def _command_int(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    return _ack(ap, sched, m, now, Command.from_int(m))


def _setpoint(ap: Autopilot, m: Message, now: float, sp: Setpoint | None) -> Replies:
    if sp is None:
        ap.counters.setpoints_ignored += 1
        return []
    ap.note_setpoint(now, sp.vel)
    ap.apply_setpoint(now, sp.pos, sp.vel, sp.yaw, sp.yaw_rate, sp.acc)
    return []


def _local_target(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if not for_me(ap, m.target_system, m.target_component):
        return []
    return _setpoint(ap, m, now, decode_local_setpoint(m, ap.kin, ap.rules.nan_setpoint_is_unset))


def _global_target(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if not for_me(ap, m.target_system, m.target_component):
        return []
    return _setpoint(ap, m, now, decode_global_setpoint(m, ap))


def _param_list(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if not for_me(ap, m.target_system, m.target_component):
        return []
    return [ap.params.value_message(i) for i in range(len(ap.params))]


def _param_read(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if not for_me(ap, m.target_system, m.target_component):
        return []
    idx = ap.params.find(m.param_id, m.param_index)
    return [] if idx is None else [ap.params.value_message(idx)]


def _param_set(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if not for_me(ap, m.target_system, m.target_component):
        return []
    idx = ap.params.set_from_wire(m.param_id, m.param_value, m.param_type)
    return [] if idx is None else [ap.params.value_message(idx)]


def _ping(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if m.target_system != 0:
        return []  # a response to someone else's ping
    return [_T.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent())]


def _timesync(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if m.tc1 != 0:
        return []
    return [_T.MAVLink_timesync_message(max(1, int((now - ap.boot_time) * 1e9)), m.ts1)]


def _mission_list(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if not for_me(ap, m.target_system, m.target_component):
        return []
    return [_T.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), 0,
                                             m.mission_type)]


# ArduPilot's legacy stream groups (REQUEST_DATA_STREAM), for pymavlink scripts.
_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    _T.MAV_DATA_STREAM_EXTENDED_STATUS: (_T.MAVLINK_MSG_ID_SYS_STATUS,
                                         _T.MAVLINK_MSG_ID_GPS_RAW_INT),
    _T.MAV_DATA_STREAM_POSITION: (_T.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                  _T.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    _T.MAV_DATA_STREAM_EXTRA1: (_T.MAVLINK_MSG_ID_ATTITUDE,),
    _T.MAV_DATA_STREAM_EXTRA2: (_T.MAVLINK_MSG_ID_VFR_HUD,),
    _T.MAV_DATA_STREAM_EXTRA3: (_T.MAVLINK_MSG_ID_BATTERY_STATUS,
                                _T.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
}


def _data_stream(ap: Autopilot, sched: TelemetrySchedule, m: Message, now: float) -> Replies:
    if (ap.rules.personality is not Personality.ARDUCOPTER
            or not for_me(ap, m.target_system, m.target_component)):
        return []
    groups = (list(_STREAM_GROUPS.values()) if m.req_stream_id == _T.MAV_DATA_STREAM_ALL
              else [_STREAM_GROUPS.get(m.req_stream_id, ())])
    interval_us = 1e6 / m.req_message_rate if m.start_stop and m.req_message_rate > 0 else -1
    for group in groups:
        for mid in group:
            sched.set_interval_us(mid, interval_us, now)
    return []


_HANDLERS: dict[int, _Handler] = {
    _T.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    _T.MAVLINK_MSG_ID_COMMAND_LONG: _command_long,
    _T.MAVLINK_MSG_ID_COMMAND_INT: _command_int,
    _T.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _local_target,
    _T.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: _global_target,
    _T.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _param_list,
    _T.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _param_read,
    _T.MAVLINK_MSG_ID_PARAM_SET: _param_set,
    _T.MAVLINK_MSG_ID_PING: _ping,
    _T.MAVLINK_MSG_ID_TIMESYNC: _timesync,
    _T.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: _mission_list,
    _T.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: _data_stream,
}


def handle_message(ap: Autopilot, sched: TelemetrySchedule, msg: Message, now: float) -> Replies:
    """Replies to one incoming message (unknown or unhandled types are ignored and counted)."""
    handler = _HANDLERS.get(msg.get_msgId())
    if handler is None:
        ap.counters.rx_ignored += 1
        return []
    return handler(ap, sched, msg, now)
