"""ArduCopter 4.5 personality: mode numbers, flags, checks, ACK codes and parameters."""

from __future__ import annotations

from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.battery import ChargeLevel
from sitl_mock.guidance import GuidanceLimits
from sitl_mock.kinematics import Airframe
from sitl_mock.modes import Behaviour, CopterMode, Personality
from sitl_mock.params import INT8, INT16, INT32, REAL32, ParamDef, ParamEncoding, ParamStore
from sitl_mock.personality import (
    CAPABILITIES,
    ArmRefusal,
    AutopilotRules,
    ModeRequest,
    Outcome,
    finite_int,
)

_F = mavlink
_ALWAYS = _F.MAV_MODE_FLAG_STABILIZE_ENABLED | _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED


class ArduCopterRules(AutopilotRules):
    """ArduCopter 4.5 behaviour."""

    personality = Personality.ARDUCOPTER
    autopilot_type = _F.MAV_AUTOPILOT_ARDUPILOTMEGA
    param_encoding = ParamEncoding.C_CAST
    capabilities = CAPABILITIES | _F.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    flight_sw_version = (4 << 24) | (5 << 16) | (7 << 8) | 0xFF
    setpoint_liftoff = False  # GUIDED needs NAV_TAKEOFF before setpoints move it
    force_arm_magic = 2989.0
    sends_position_without_gps = True  # the EKF keeps publishing while dead-reckoning
    reverts_mode_on_disarm = False
    needs_setpoint_stream = False
    # real: GPS fix ~11 s after boot, "EKF3 IMU0 is using GPS" ~40 s (../shared/sitl/README)
    ekf_settle_s = 10.0
    checks_modes_disarmed = False  # Copter::set_mode: "allow switching to any mode if disarmed"
    reports_ekf_status = True
    nan_setpoint_is_unset = False
    ekf_ready_text = "EKF3 IMU0 is using GPS"
    _ARM_TEXTS: ClassVar[dict[ArmRefusal, str]] = {
        ArmRefusal.MODE: "Arm: Mode not armable",
        ArmRefusal.POSITION: "Arm: Need Position Estimate",
        ArmRefusal.OFFBOARD_SIGNAL: "Arm: Mode not armable",
        ArmRefusal.BATTERY: "Arm: Battery below minimum arming voltage",
    }

    def arm_denied_text(self, reason: ArmRefusal) -> str:
        return self._ARM_TEXTS[reason]

    _BEHAVIOUR: ClassVar[dict[int, Behaviour]] = {
        CopterMode.STABILIZE: Behaviour.HOVER, CopterMode.ACRO: Behaviour.HOVER,
        CopterMode.ALT_HOLD: Behaviour.HOVER, CopterMode.AUTO: Behaviour.MISSION,
        CopterMode.GUIDED: Behaviour.GUIDED, CopterMode.LOITER: Behaviour.HOVER,
        CopterMode.RTL: Behaviour.RTL, CopterMode.CIRCLE: Behaviour.HOVER,
        CopterMode.LAND: Behaviour.LAND, CopterMode.DRIFT: Behaviour.HOVER,
        CopterMode.SPORT: Behaviour.HOVER, CopterMode.POSHOLD: Behaviour.HOVER,
        CopterMode.BRAKE: Behaviour.HOVER, CopterMode.SMART_RTL: Behaviour.RTL,
    }
    _GUIDED_FLAG = frozenset({CopterMode.AUTO, CopterMode.RTL, CopterMode.LOITER,
                              CopterMode.GUIDED, CopterMode.CIRCLE, CopterMode.POSHOLD,
                              CopterMode.BRAKE, CopterMode.SMART_RTL})
    _NEEDS_GPS = _GUIDED_FLAG | {CopterMode.DRIFT}
    _ARMABLE = frozenset({CopterMode.STABILIZE, CopterMode.ACRO, CopterMode.ALT_HOLD,
                          CopterMode.GUIDED, CopterMode.LOITER, CopterMode.POSHOLD,
                          CopterMode.DRIFT, CopterMode.SPORT})

    @property
    def refused_result(self) -> int:
        return _F.MAV_RESULT_FAILED

    @property
    def initial_mode(self) -> int:
        return CopterMode.STABILIZE

    def param_defs(self, sysid: int) -> list[ParamDef]:
        return [
            ParamDef("SYSID_THISMAV", INT16, sysid), ParamDef("FRAME_CLASS", INT8, 1),
            ParamDef("WPNAV_SPEED", REAL32, 1000.0), ParamDef("WPNAV_SPEED_UP", REAL32, 250.0),
            ParamDef("WPNAV_SPEED_DN", REAL32, 150.0), ParamDef("LAND_SPEED", INT16, 50),
            ParamDef("RTL_ALT", INT32, 1500), ParamDef("GUID_TIMEOUT", REAL32, 3.0),
            ParamDef("DISARM_DELAY", INT8, 10), ParamDef("ARMING_CHECK", INT32, 1),
            ParamDef("BATT_CAPACITY", INT32, 5000), ParamDef("BATT_LOW_VOLT", REAL32, 14.0),
            ParamDef("BATT_CRT_VOLT", REAL32, 13.2), ParamDef("BATT_LOW_MAH", REAL32, 0.0),
            ParamDef("BATT_CRT_MAH", REAL32, 0.0), ParamDef("BATT_FS_LOW_ACT", INT8, 0),
            ParamDef("BATT_FS_CRT_ACT", INT8, 0),
        ]

    def behaviour(self, custom_mode: int) -> Behaviour | None:
        try:
            return self._BEHAVIOUR.get(CopterMode(custom_mode))
        except ValueError:
            return None

    def mode_name(self, custom_mode: int) -> str:
        try:
            return CopterMode(custom_mode).name
        except ValueError:
            return f"MODE({custom_mode})"

    def base_mode_flags(self, custom_mode: int) -> int:
        guided = _F.MAV_MODE_FLAG_GUIDED_ENABLED if custom_mode in self._GUIDED_FLAG else 0
        return _ALWAYS | guided

    def needs_position(self, custom_mode: int) -> bool:
        return custom_mode in self._NEEDS_GPS

    def can_arm_in(self, custom_mode: int) -> bool:
        return custom_mode in self._ARMABLE

    def decode_set_mode(self, base_mode: float, p2: float, p3: float) -> ModeRequest:
        base = finite_int(base_mode)
        if base is None or not base & _F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return ModeRequest(Outcome.DENIED)
        mode = finite_int(p2)
        if mode is None or self.behaviour(mode) is None:
            return ModeRequest(Outcome.REFUSED)
        return ModeRequest(custom_mode=mode)

    def mode_for(self, behaviour: Behaviour) -> int:
        return {Behaviour.HOVER: CopterMode.LOITER, Behaviour.LAND: CopterMode.LAND,
                Behaviour.RTL: CopterMode.RTL, Behaviour.GUIDED: CopterMode.GUIDED,
                Behaviour.TAKEOFF: CopterMode.GUIDED}[behaviour]

    def limits(self, params: ParamStore) -> GuidanceLimits:
        return GuidanceLimits(
            cruise_m_s=params.get("WPNAV_SPEED") / 100.0,
            takeoff_up_m_s=params.get("WPNAV_SPEED_UP") / 100.0,
            land_fast_m_s=params.get("WPNAV_SPEED_DN") / 100.0,
            land_slow_m_s=params.get("LAND_SPEED") / 100.0, land_slow_below_m=10.0,
            rtl_alt_m=params.get("RTL_ALT") / 100.0, setpoint_liftoff=False)

    def airframe(self, params: ParamStore) -> Airframe:
        return Airframe()  # GUIDED velocity is limited by the airframe, not by WPNAV_*

    def guided_velocity_timeout(self, params: ParamStore) -> float | None:
        return params.get("GUID_TIMEOUT")

    def offboard_loss_timeout(self, params: ParamStore) -> float | None:
        return None

    def disarm_delay(self, params: ParamStore, behaviour: Behaviour, has_flown: bool) -> float:
        if behaviour in (Behaviour.LAND, Behaviour.RTL) and has_flown:
            return 1.0  # land detector trigger, then LAND/RTL disarm at once
        return params.get("DISARM_DELAY")

    def battery_level(self, params: ParamStore, fraction: float, volts: float) -> ChargeLevel:
        remaining_mah = fraction * params.get("BATT_CAPACITY")

        def below(volt_param: str, mah_param: str) -> bool:
            v, m = params.get(volt_param), params.get(mah_param)
            return (v > 0 and volts < v) or (m > 0 and remaining_mah < m)

        if below("BATT_CRT_VOLT", "BATT_CRT_MAH"):
            return ChargeLevel.CRITICAL
        if below("BATT_LOW_VOLT", "BATT_LOW_MAH"):
            return ChargeLevel.LOW
        return ChargeLevel.OK

    def battery_failsafe(self, params: ParamStore, level: ChargeLevel) -> Behaviour | None:
        name = {ChargeLevel.LOW: "BATT_FS_LOW_ACT", ChargeLevel.CRITICAL: "BATT_FS_CRT_ACT"}
        if level not in name:
            return None
        action = int(params.get(name[level]))
        # 1 Land, 2 RTL, 3 SmartRTL->RTL, 4 SmartRTL->Land: the mock has no SmartRTL path.
        return {1: Behaviour.LAND, 2: Behaviour.RTL, 3: Behaviour.RTL,
                4: Behaviour.LAND}.get(action)
