"""Flight-mode vocabulary of the two personalities, as the real autopilots number them.

The numbers are protocol: clients put them into DO_SET_MODE and read them back from
HEARTBEAT.custom_mode, so they are IntEnums copied from ArduCopter's ``mode.h`` and PX4's
``px4_custom_mode.h``, never magic numbers in the code that uses them.
"""

from __future__ import annotations

from enum import Enum, IntEnum, StrEnum


class Personality(StrEnum):
    """Which autopilot the mock imitates."""

    ARDUCOPTER = "arducopter"
    PX4 = "px4"


class CopterMode(IntEnum):
    """ArduCopter ``Mode::Number`` (HEARTBEAT.custom_mode, DO_SET_MODE param2)."""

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


class Px4MainMode(IntEnum):
    """PX4 ``PX4_CUSTOM_MAIN_MODE_*`` (bits 16..23 of custom_mode)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4SubMode(IntEnum):
    """PX4 ``PX4_CUSTOM_SUB_MODE_AUTO_*`` (bits 24..31 of custom_mode, main mode AUTO)."""

    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class Behaviour(Enum):
    """What the vehicle does in a mode; personalities map their modes onto these."""

    HOVER = "hover"  # brake, then hold position (loiter, hold, position/altitude modes)
    GUIDED = "guided"  # follow external setpoints (ArduCopter GUIDED, PX4 OFFBOARD)
    TAKEOFF = "takeoff"  # climb to a target altitude, then hover
    LAND = "land"  # descend at landing speed, then disarm
    RTL = "rtl"  # climb, fly home, land
    MISSION = "mission"  # no mission support: behaves like HOVER


def px4_custom_mode(main: Px4MainMode, sub: Px4SubMode = Px4SubMode.NONE) -> int:
    """Pack PX4 main/sub mode into HEARTBEAT.custom_mode: ``(sub << 24) | (main << 16)``."""
    return (int(sub) << 24) | (int(main) << 16)


def px4_split_custom_mode(custom_mode: int) -> tuple[int, int]:
    """Inverse of :func:`px4_custom_mode`: ``(main, sub)`` as plain ints (may be unknown)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
