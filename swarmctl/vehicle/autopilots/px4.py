"""PX4: OFFBOARD for velocity control, AUTO.LOITER ("Hold") to hold, numbers from
``px4_custom_mode.h``; its quirks around OFFBOARD."""

from __future__ import annotations

import enum
from typing import ClassVar

from swarmctl.vehicle.autopilots.base import (
    CUSTOM_MODE_ENABLED,
    NAN,
    FailsafeParam,
    ParamType,
    Profile,
    need_position,
)
from swarmctl.vehicle.settings import LinkOptions
from swarmctl.vehicle.types import Autopilot, FlightMode, LossHold

MAV_AUTOPILOT_PX4 = 12
HOLD_ON_OFFBOARD_LOSS = 5  # COM_OBL_RC_ACT: 5 = Hold (0, the default, is Position mode)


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


AUTO_MODES = {
    Px4Auto.TAKEOFF: FlightMode.TAKEOFF,
    Px4Auto.LOITER: FlightMode.HOLD,
    Px4Auto.MISSION: FlightMode.MISSION,
    Px4Auto.RTL: FlightMode.RTL,
    Px4Auto.LAND: FlightMode.LAND,
}
MAIN_MODES = {
    Px4Main.OFFBOARD: FlightMode.GUIDED,
    Px4Main.MANUAL: FlightMode.MANUAL,
    Px4Main.ALTCTL: FlightMode.MANUAL,
    Px4Main.POSCTL: FlightMode.MANUAL,
    Px4Main.ACRO: FlightMode.MANUAL,
    Px4Main.STABILIZED: FlightMode.MANUAL,
}


class Px4(Profile):
    autopilot = Autopilot.PX4
    mav_autopilot = MAV_AUTOPILOT_PX4
    title = "PX4"
    requests: ClassVar[dict[FlightMode, int]] = {
        FlightMode.GUIDED: px4_custom_mode(Px4Main.OFFBOARD),
        FlightMode.HOLD: px4_custom_mode(Px4Main.AUTO, Px4Auto.LOITER),
        FlightMode.LAND: px4_custom_mode(Px4Main.AUTO, Px4Auto.LAND),
        FlightMode.RTL: px4_custom_mode(Px4Main.AUTO, Px4Auto.RTL),
    }
    # it accepts OFFBOARD only while setpoints arrive: half a second of them first, even
    # over a lossy radio
    stream_before_guided_s = 0.5
    bytewise_params = True  # MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE

    def decode_mode(self, custom_mode: int) -> FlightMode:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main == Px4Main.AUTO:
            return AUTO_MODES.get(sub, FlightMode.OTHER)  # type: ignore[call-overload]
        return MAIN_MODES.get(main, FlightMode.OTHER)  # type: ignore[call-overload]

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return CUSTOM_MODE_ENABLED, float(main), float(sub)

    def failsafe_params(self, options: LinkOptions) -> list[FailsafeParam]:
        return [
            FailsafeParam(
                "COM_OF_LOSS_T", options.offboard_loss_timeout_s, ParamType.REAL32,
                "offboard loss is declared this long after the last setpoint",
            ),
            FailsafeParam(
                "COM_OBL_RC_ACT", HOLD_ON_OFFBOARD_LOSS, ParamType.INT32,
                "after offboard loss: Hold (the default 0, Position mode, sinks without RC)",
            ),
            FailsafeParam(
                "MPC_ACC_HOR", options.px4_hold_accel_m_s2, ParamType.REAL32,
                "Hold brakes this hard (the default 3 m/s^2 stops a dead agent's drone late)",
            ),
            FailsafeParam(
                "MPC_JERK_AUTO", options.px4_hold_jerk_m_s3, ParamType.REAL32,
                "Hold's braking builds up this fast (the default 4 m/s^3 delays it)",
            ),
        ]  # fmt: skip

    def loss_hold(self, options: LinkOptions) -> LossHold | None:
        """COM_OF_LOSS_T after the last setpoint, Hold (COM_OBL_RC_ACT, as set at connect)."""
        return LossHold(FlightMode.HOLD, options.offboard_loss_timeout_s)

    def takeoff_params(self, altitude_m: float, ground_amsl_m: float | None) -> tuple[float, ...]:
        """param7 is AMSL: from where the vehicle stands now, not its boot-time home."""
        return NAN, 0, 0, NAN, NAN, NAN, need_position(ground_amsl_m) + altitude_m

    def stranded(self, armed: bool, mode: FlightMode, streaming: bool) -> bool:
        """After a landing: disarmed, back in OFFBOARD (its last mode), no setpoint stream
        of ours, where it cannot arm."""
        return not armed and mode is FlightMode.GUIDED and not streaming


PROFILE = Px4()
