"""ArduCopter and PX4 flight-mode numbers, both ways, for the MAVLink adapter.

Written from the firmware's own tables (ArduCopter ``mode.h``; PX4 ``px4_custom_mode.h``),
on purpose independently of sitl_mock's copy: a wrong number in one of them is caught by
the tests that fly one against the other.
"""

from __future__ import annotations

import enum

from swarmctl.vehicle.types import Autopilot, FlightMode


class CopterMode(enum.IntEnum):
    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    POSHOLD = 16
    BRAKE = 17
    SMART_RTL = 21
    AUTO_RTL = 27


class Px4Main(enum.IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4Auto(enum.IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 packs its modes into custom_mode as (sub << 24) | (main << 16)."""
    return (sub << 24) | (main << 16)


_COPTER = {
    CopterMode.GUIDED: FlightMode.GUIDED,
    CopterMode.LOITER: FlightMode.HOLD,
    CopterMode.POSHOLD: FlightMode.HOLD,
    CopterMode.BRAKE: FlightMode.HOLD,
    CopterMode.RTL: FlightMode.RTL,
    CopterMode.SMART_RTL: FlightMode.RTL,
    CopterMode.AUTO_RTL: FlightMode.RTL,
    CopterMode.LAND: FlightMode.LAND,
    CopterMode.AUTO: FlightMode.MISSION,
    CopterMode.STABILIZE: FlightMode.MANUAL,
    CopterMode.ACRO: FlightMode.MANUAL,
    CopterMode.ALT_HOLD: FlightMode.MANUAL,
    CopterMode.SPORT: FlightMode.MANUAL,
    CopterMode.DRIFT: FlightMode.MANUAL,
}
_PX4_AUTO = {
    Px4Auto.TAKEOFF: FlightMode.TAKEOFF,
    Px4Auto.LOITER: FlightMode.HOLD,
    Px4Auto.MISSION: FlightMode.MISSION,
    Px4Auto.RTL: FlightMode.RTL,
    Px4Auto.LAND: FlightMode.LAND,
}
_PX4_MAIN = {
    Px4Main.OFFBOARD: FlightMode.GUIDED,
    Px4Main.MANUAL: FlightMode.MANUAL,
    Px4Main.ALTCTL: FlightMode.MANUAL,
    Px4Main.POSCTL: FlightMode.MANUAL,
    Px4Main.ACRO: FlightMode.MANUAL,
    Px4Main.STABILIZED: FlightMode.MANUAL,
}

# what the link asks for when it wants a mode (hold: BRAKE needs no RC input on a real
# ArduCopter, unlike LOITER, so a companion-computer hold never depends on a transmitter;
# like GUIDED it needs a position estimate, and on the ground it does not hold spun up)
REQUEST = {
    Autopilot.ARDUPILOT: {
        FlightMode.GUIDED: int(CopterMode.GUIDED),
        FlightMode.HOLD: int(CopterMode.BRAKE),
        FlightMode.LAND: int(CopterMode.LAND),
        FlightMode.RTL: int(CopterMode.RTL),
    },
    Autopilot.PX4: {
        FlightMode.GUIDED: px4_custom_mode(Px4Main.OFFBOARD),
        FlightMode.HOLD: px4_custom_mode(Px4Main.AUTO, Px4Auto.LOITER),
        FlightMode.LAND: px4_custom_mode(Px4Main.AUTO, Px4Auto.LAND),
        FlightMode.RTL: px4_custom_mode(Px4Main.AUTO, Px4Auto.RTL),
    },
}


def decode(autopilot: Autopilot, custom_mode: int) -> FlightMode:
    """The heartbeat's custom_mode as a FlightMode."""
    if autopilot is Autopilot.ARDUPILOT:
        try:
            return _COPTER.get(CopterMode(custom_mode), FlightMode.OTHER)
        except ValueError:
            return FlightMode.OTHER
    if autopilot is Autopilot.PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main == Px4Main.AUTO:
            return _PX4_AUTO.get(sub, FlightMode.OTHER)  # type: ignore[call-overload]
        return _PX4_MAIN.get(main, FlightMode.OTHER)  # type: ignore[call-overload]
    return FlightMode.UNKNOWN


CUSTOM_MODE_ENABLED = 1.0  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, DO_SET_MODE param1


def set_mode_params(autopilot: Autopilot, custom_mode: int) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 for a custom mode (base flag, then the numbers)."""
    custom_flag = CUSTOM_MODE_ENABLED
    if autopilot is Autopilot.PX4:
        return custom_flag, float((custom_mode >> 16) & 0xFF), float((custom_mode >> 24) & 0xFF)
    return custom_flag, float(custom_mode), 0.0
