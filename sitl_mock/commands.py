"""COMMAND_LONG / COMMAND_INT handlers: one function per MAV_CMD, looked up in a table.

Each handler takes the autopilot, its telemetry schedule, the normalised
:class:`Command` and ``now``; it returns a domain :class:`Outcome` (the personality turns
it into MAV_RESULT) and messages to send after the COMMAND_ACK. Commands absent from the
personality's table are answered MAV_RESULT_UNSUPPORTED. Parameters may be NaN (PX4
clients send NaN for "unset"): every handler checks before using a value.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.autopilot import Autopilot
from sitl_mock.kinematics import Vec3, wrap_pi
from sitl_mock.modes import Behaviour, Personality
from sitl_mock.personality import Outcome
from sitl_mock.telemetry import BUILDERS, Message, TelemetrySchedule

_INT32_UNSET = 0x7FFFFFFF  # COMMAND_INT x/y "not set"
_GLOBAL_RELATIVE_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


@dataclass(frozen=True, slots=True)
class Command:
    """COMMAND_LONG or COMMAND_INT, normalised. ``lat``/``lon`` are NaN when unset."""

    command: int
    p: tuple[float, ...]
    lat: float
    lon: float
    frame: int | None = None

    @classmethod
    def from_long(cls, m: Message) -> Command:
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        return cls(m.command, p, float(m.param5), float(m.param6))

    @classmethod
    def from_int(cls, m: Message) -> Command:
        def deg(v: int) -> float:
            return math.nan if v == _INT32_UNSET else v * 1e-7
        p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        return cls(m.command, p, deg(m.x), deg(m.y), m.frame)


Result = tuple[Outcome, list[Message]]
Handler = Callable[[Autopilot, TelemetrySchedule, Command, float], Result]


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _arm_disarm(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    action, magic = c.p[0], c.p[1]
    if not _finite(action) or round(action) not in (0, 1):
        return Outcome.UNSUPPORTED, []
    if round(action) == 1:
        force = ap.rules.force_arm_magic is not None and magic == ap.rules.force_arm_magic
        return ap.arm(now, force=force), []
    return ap.disarm(now, force=magic == ap.rules.force_disarm_magic), []


def _takeoff_px4(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    """PX4: AUTO_TAKEOFF to param7 (AMSL) or home + MIS_TAKEOFF_ALT when param7 is NaN."""
    if not ap.position_ok:
        return Outcome.REFUSED, []
    alt_amsl = c.p[6]
    above_origin = (alt_amsl - ap.origin[2] if _finite(alt_amsl)
                    else -ap.home_ned[2] + ap.params.get("MIS_TAKEOFF_ALT"))
    mode = ap.rules.mode_for(Behaviour.TAKEOFF)
    return ap.set_mode(mode, now, takeoff_alt_m=above_origin), []


def _takeoff_copter(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    """ArduCopter: GUIDED, armed and landed; param7 is the altitude above home in metres."""
    alt = c.p[6]
    if (ap.behaviour is not Behaviour.GUIDED or not ap.armed or not ap.kin.on_ground
            or not _finite(alt) or alt <= 0.0):
        return Outcome.REFUSED, []
    ap.guided_takeoff(alt)
    return Outcome.ACCEPTED, []


def _land(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    return ap.set_behaviour(Behaviour.LAND, now), []


def _rtl(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    return ap.set_behaviour(Behaviour.RTL, now), []


def _loiter(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    return ap.set_behaviour(Behaviour.HOVER, now), []


def _set_mode(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    req = ap.rules.decode_set_mode(c.p[0], c.p[1], c.p[2])
    if req.outcome is not None:
        return req.outcome, []
    if req.custom_mode is None:
        return Outcome.ACCEPTED, []
    return ap.set_mode(req.custom_mode, now), []


def _valid_latlon(c: Command) -> bool:
    """NaN (unset) or a real coordinate; anything else is an invalid parameter."""
    lat_ok = not _finite(c.lat) or -90.0 <= c.lat <= 90.0
    lon_ok = not _finite(c.lon) or -180.0 <= c.lon <= 180.0
    return lat_ok and lon_ok and (not _finite(c.p[6]) or abs(c.p[6]) < 1e5)


def _global_target(ap: Autopilot, c: Command) -> Vec3:
    """DO_REPOSITION/SET_HOME target in the vehicle's NED frame (NaN fields keep current)."""
    lat, lon, alt = ap.geo
    lat = c.lat if _finite(c.lat) else lat
    lon = c.lon if _finite(c.lon) else lon
    z = c.p[6]
    if _finite(z):
        home_amsl = ap.origin[2] - ap.home_ned[2]
        alt = z + home_amsl if c.frame in _GLOBAL_RELATIVE_FRAMES else z
    n, e, d = pymap3d.geodetic2ned(lat, lon, alt, *ap.origin)
    return float(n), float(e), float(d)


def _reposition(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    speed, flags = c.p[0], c.p[1]
    change_mode = _finite(flags) and int(flags) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    if ap.rules.personality is Personality.PX4:
        if not change_mode or int(flags) & ~mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            return Outcome.UNSUPPORTED, []  # Commander wants exactly the change-mode flag
    elif ap.behaviour is not Behaviour.GUIDED and not change_mode:
        return Outcome.DENIED, []
    if not _valid_latlon(c):
        return Outcome.DENIED, []
    target = _global_target(ap, c)
    return ap.reposition(now, target, speed if _finite(speed) and speed > 0 else None), []


def _change_speed(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    speed = c.p[1]
    if not _finite(speed) or speed <= 0:
        return Outcome.DENIED, []
    ap.nav = replace(ap.nav, speed_h=speed)
    return Outcome.ACCEPTED, []


def _set_home(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    if _finite(c.p[0]) and round(c.p[0]) == 1:
        ap.set_home(ap.kin.pos)
        return Outcome.ACCEPTED, []
    if not _finite(c.lat, c.lon, c.p[6]) or not _valid_latlon(c):
        return Outcome.DENIED, []
    ap.set_home(_global_target(ap, replace(c, frame=mavlink.MAV_FRAME_GLOBAL)))
    return Outcome.ACCEPTED, []


def _msg_id(value: float) -> int | None:
    return int(value) if _finite(value) and 0 <= value < 2**24 else None


def _set_message_interval(ap: Autopilot, sched: TelemetrySchedule, c: Command,
                          now: float) -> Result:
    mid = _msg_id(c.p[0])
    if mid is None or not sched.set_interval_us(mid, c.p[1], now):
        return Outcome.DENIED, []
    return Outcome.ACCEPTED, []


def _get_message_interval(ap: Autopilot, sched: TelemetrySchedule, c: Command,
                          now: float) -> Result:
    mid = _msg_id(c.p[0])
    if mid is None or mid not in BUILDERS:
        return Outcome.DENIED, []
    return Outcome.ACCEPTED, [mavlink.MAVLink_message_interval_message(mid, sched.interval_us(mid))]


def _request_message(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    mid = _msg_id(c.p[0])
    builder = BUILDERS.get(mid) if mid is not None else None
    msg = builder(ap, now) if builder is not None else None
    if msg is None:
        return Outcome.DENIED, []
    return Outcome.ACCEPTED, [msg]


def _request_capabilities(ap: Autopilot, sched: TelemetrySchedule, c: Command,
                          now: float) -> Result:
    return Outcome.ACCEPTED, [BUILDERS[mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION](ap, now)]


def _condition_yaw(ap: Autopilot, sched: TelemetrySchedule, c: Command, now: float) -> Result:
    """ArduCopter CONDITION_YAW in GUIDED: param1 angle deg, param3 direction, param4 relative."""
    angle, direction, relative = c.p[0], c.p[2], c.p[3]
    if ap.behaviour is not Behaviour.GUIDED or not _finite(angle):
        return Outcome.REFUSED, []
    yaw = math.radians(angle)
    if _finite(relative) and relative != 0:
        sign = -1.0 if _finite(direction) and direction < 0 else 1.0
        yaw = ap.kin.yaw + sign * yaw
    ap.nav = replace(ap.nav, yaw=wrap_pi(yaw), yaw_rate=None)
    return Outcome.ACCEPTED, []


_C = mavlink
_COMMON: dict[int, Handler] = {
    _C.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    _C.MAV_CMD_NAV_LAND: _land,
    _C.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    _C.MAV_CMD_NAV_LOITER_UNLIM: _loiter,
    _C.MAV_CMD_DO_SET_MODE: _set_mode,
    _C.MAV_CMD_DO_REPOSITION: _reposition,
    _C.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    _C.MAV_CMD_DO_SET_HOME: _set_home,
    _C.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    _C.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    _C.MAV_CMD_REQUEST_MESSAGE: _request_message,
    _C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_capabilities,
}
HANDLERS: dict[Personality, dict[int, Handler]] = {
    Personality.PX4: {**_COMMON, _C.MAV_CMD_NAV_TAKEOFF: _takeoff_px4},
    Personality.ARDUCOPTER: {**_COMMON, _C.MAV_CMD_NAV_TAKEOFF: _takeoff_copter,
                             _C.MAV_CMD_CONDITION_YAW: _condition_yaw},
}


def run_command(ap: Autopilot, sched: TelemetrySchedule, cmd: Command, now: float) -> tuple[
        int, list[Message]]:
    """MAV_RESULT and follow-up messages for one command."""
    handler = HANDLERS[ap.rules.personality].get(cmd.command)
    if handler is None:
        ap.counters.commands_unsupported += 1
        return mavlink.MAV_RESULT_UNSUPPORTED, []
    outcome, extra = handler(ap, sched, cmd, now)
    if outcome is Outcome.UNSUPPORTED:
        ap.counters.commands_unsupported += 1
    return ap.rules.result(outcome), extra
