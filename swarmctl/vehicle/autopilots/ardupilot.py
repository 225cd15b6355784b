"""ArduCopter: GUIDED for velocity control, BRAKE to hold, its numbers from ``mode.h``.

Written from the firmware's own tables, on purpose independently of sitl_mock's copy: a
wrong number in one of them is caught by the tests that fly one against the other.
"""

from __future__ import annotations

import enum
from typing import ClassVar

from swarmctl.vehicle.autopilots.base import NAN, FailsafeParam, ParamType, Profile
from swarmctl.vehicle.settings import LinkOptions
from swarmctl.vehicle.types import Autopilot, FlightMode

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
EKF_STATUS_REPORT = 193  # MAVLINK_MSG_ID: its position estimate, asked for at 2 Hz
# ArduPilot arms (in GUIDED) only with an absolute horizontal position, not dead-reckoning
# (Copter::ekf_has_absolute_position once armed): EKF_STATUS_REPORT flags
EKF_POS_HORIZ_ABS = 16
EKF_CONST_POS_MODE = 128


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


MODES = {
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


class ArduCopter(Profile):
    autopilot = Autopilot.ARDUPILOT
    mav_autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    title = "ArduCopter"
    # hold: BRAKE needs no RC input on a real ArduCopter, unlike LOITER, so a companion-
    # computer hold never depends on a transmitter; like GUIDED it needs a position
    # estimate, and on the ground it does not hold spun up
    requests: ClassVar[dict[FlightMode, int]] = {
        FlightMode.GUIDED: int(CopterMode.GUIDED),
        FlightMode.HOLD: int(CopterMode.BRAKE),
        FlightMode.LAND: int(CopterMode.LAND),
        FlightMode.RTL: int(CopterMode.RTL),
    }
    extra_streams = ((EKF_STATUS_REPORT, 2.0),)
    arm_mode = FlightMode.GUIDED  # companion computers arm there; its GUIDED takeoff needs it

    def decode_mode(self, custom_mode: int) -> FlightMode:
        try:
            return MODES.get(CopterMode(custom_mode), FlightMode.OTHER)
        except ValueError:
            return FlightMode.OTHER

    def failsafe_params(self, options: LinkOptions) -> list[FailsafeParam]:
        return [
            FailsafeParam(
                "GUID_TIMEOUT", options.guided_timeout_s, ParamType.REAL32,
                "GUIDED brakes this long after the last velocity setpoint",
            ),
        ]  # fmt: skip

    def takeoff_params(self, altitude_m: float, ground_amsl_m: float | None) -> tuple[float, ...]:
        """GUIDED takeoff: param7 is the altitude above home."""
        return 0, 0, 0, NAN, 0, 0, altitude_m

    def position_estimate(self, ekf_flags: int | None) -> bool:
        """The EKF uses GPS: an absolute horizontal position, not constant-position mode
        (its GPS fix and home come ~20 s before that; its SYS_STATUS pre-arm bit is
        computed for the current mode, and STABILIZE after boot needs no position)."""
        return bool(ekf_flags and ekf_flags & EKF_POS_HORIZ_ABS
                    and not ekf_flags & EKF_CONST_POS_MODE)  # fmt: skip


PROFILE = ArduCopter()
