"""PX4 v1.14 multicopter personality: custom modes, flags, checks, ACK codes, parameters."""

from __future__ import annotations

from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.battery import ChargeLevel
from sitl_mock.guidance import GuidanceLimits
from sitl_mock.kinematics import Airframe
from sitl_mock.modes import (
    Behaviour,
    Personality,
    Px4MainMode,
    Px4SubMode,
    px4_custom_mode,
    px4_split_custom_mode,
)
from sitl_mock.params import INT32, REAL32, ParamDef, ParamEncoding, ParamStore
from sitl_mock.personality import (
    CAPABILITIES,
    ArmRefusal,
    AutopilotRules,
    ModeRequest,
    Outcome,
    finite_int,
)

_F = mavlink
_MANUAL = _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
_AUTO = (_F.MAV_MODE_FLAG_AUTO_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
         | _F.MAV_MODE_FLAG_GUIDED_ENABLED)


def _px4(main: Px4MainMode, sub: Px4SubMode = Px4SubMode.NONE) -> int:
    return px4_custom_mode(main, sub)


class Px4Rules(AutopilotRules):
    """PX4 v1.14 multicopter behaviour."""

    personality = Personality.PX4
    autopilot_type = _F.MAV_AUTOPILOT_PX4
    param_encoding = ParamEncoding.BYTEWISE
    capabilities = CAPABILITIES | _F.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    flight_sw_version = (1 << 24) | (14 << 16) | (0 << 8) | 0xFF
    setpoint_liftoff = True  # OFFBOARD takes off on an upward setpoint
    force_arm_magic = None  # Commander runs the checks for any external arm request
    sends_position_without_gps = False  # no GLOBAL_POSITION_INT without a valid estimate
    reverts_mode_on_disarm = True
    needs_setpoint_stream = True
    ekf_settle_s = 3.0  # real SIH: ready to arm ~5 s after start
    checks_modes_disarmed = True
    reports_ekf_status = False
    nan_setpoint_is_unset = True
    ekf_ready_text = "EKF2: global position valid"

    _HOLD = _px4(Px4MainMode.AUTO, Px4SubMode.LOITER)
    _BEHAVIOUR: ClassVar[dict[int, Behaviour]] = {
        _px4(Px4MainMode.MANUAL): Behaviour.HOVER, _px4(Px4MainMode.ALTCTL): Behaviour.HOVER,
        _px4(Px4MainMode.POSCTL): Behaviour.HOVER, _px4(Px4MainMode.ACRO): Behaviour.HOVER,
        _px4(Px4MainMode.STABILIZED): Behaviour.HOVER,
        _px4(Px4MainMode.OFFBOARD): Behaviour.GUIDED,
        _px4(Px4MainMode.AUTO, Px4SubMode.TAKEOFF): Behaviour.TAKEOFF,
        _HOLD: Behaviour.HOVER,
        _px4(Px4MainMode.AUTO, Px4SubMode.MISSION): Behaviour.MISSION,
        _px4(Px4MainMode.AUTO, Px4SubMode.RTL): Behaviour.RTL,
        _px4(Px4MainMode.AUTO, Px4SubMode.LAND): Behaviour.LAND,
        _px4(Px4MainMode.AUTO, Px4SubMode.PRECLAND): Behaviour.LAND,
    }
    _NO_POSITION = frozenset({_px4(Px4MainMode.MANUAL), _px4(Px4MainMode.ALTCTL),
                              _px4(Px4MainMode.ACRO), _px4(Px4MainMode.STABILIZED),
                              _px4(Px4MainMode.AUTO, Px4SubMode.LAND)})
    _NOT_ARMABLE = frozenset({_px4(Px4MainMode.AUTO, Px4SubMode.RTL),
                              _px4(Px4MainMode.AUTO, Px4SubMode.LAND),
                              _px4(Px4MainMode.AUTO, Px4SubMode.PRECLAND)})

    @property
    def refused_result(self) -> int:
        return _F.MAV_RESULT_TEMPORARILY_REJECTED

    @property
    def initial_mode(self) -> int:
        return self._HOLD

    def param_defs(self, sysid: int) -> list[ParamDef]:
        return [
            ParamDef("MAV_SYS_ID", INT32, sysid), ParamDef("MAV_COMP_ID", INT32, 1),
            ParamDef("MAV_TYPE", INT32, _F.MAV_TYPE_QUADROTOR),
            ParamDef("SYS_AUTOSTART", INT32, 4001), ParamDef("MIS_TAKEOFF_ALT", REAL32, 2.5),
            ParamDef("MPC_XY_VEL_MAX", REAL32, 12.0), ParamDef("MPC_XY_CRUISE", REAL32, 5.0),
            ParamDef("MPC_Z_VEL_MAX_UP", REAL32, 3.0), ParamDef("MPC_Z_VEL_MAX_DN", REAL32, 1.5),
            ParamDef("MPC_TKO_SPEED", REAL32, 1.5), ParamDef("MPC_LAND_SPEED", REAL32, 0.7),
            ParamDef("MPC_XY_VEL_P_ACC", REAL32, 1.8), ParamDef("MPC_XY_VEL_I_ACC", REAL32, 0.4),
            # SIH's linear drag per kg (SIH_MASS 1 kg), 1/s: SIH's own default is 1.0; the
            # mock has no attitude dynamics and 1.2 stands in for their lag too (fitted)
            ParamDef("SIH_KDV", REAL32, 1.2),
            ParamDef("MPC_LAND_ALT1", REAL32, 10.0), ParamDef("RTL_RETURN_ALT", REAL32, 60.0),
            ParamDef("COM_OF_LOSS_T", REAL32, 1.0), ParamDef("COM_OBL_RC_ACT", INT32, 0),
            ParamDef("MPC_ACC_HOR", REAL32, 3.0), ParamDef("MPC_JERK_AUTO", REAL32, 4.0),
            ParamDef("COM_DISARM_LAND", REAL32, 2.0), ParamDef("COM_DISARM_PRFLT", REAL32, 10.0),
            ParamDef("COM_LOW_BAT_ACT", INT32, 0), ParamDef("BAT_LOW_THR", REAL32, 0.15),
            ParamDef("BAT_CRIT_THR", REAL32, 0.07), ParamDef("BAT_EMERGEN_THR", REAL32, 0.05),
            ParamDef("BAT1_CAPACITY", REAL32, 5000.0), ParamDef("BAT1_N_CELLS", INT32, 4),
        ]

    # COM_OBL_RC_ACT: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate,
    # 7 Disarm (the mock lands for the last two: it has no free fall to terminate into)
    _OFFBOARD_LOSS: ClassVar[dict[int, int]] = {
        0: _px4(Px4MainMode.POSCTL), 1: _px4(Px4MainMode.ALTCTL), 2: _px4(Px4MainMode.MANUAL),
        3: _px4(Px4MainMode.AUTO, Px4SubMode.RTL), 4: _px4(Px4MainMode.AUTO, Px4SubMode.LAND),
        5: _HOLD, 6: _px4(Px4MainMode.AUTO, Px4SubMode.LAND),
        7: _px4(Px4MainMode.AUTO, Px4SubMode.LAND),
    }
    _MANUAL_MODES = frozenset({_px4(Px4MainMode.MANUAL), _px4(Px4MainMode.ALTCTL),
                               _px4(Px4MainMode.POSCTL), _px4(Px4MainMode.ACRO),
                               _px4(Px4MainMode.STABILIZED)})

    def offboard_loss_mode(self, params: ParamStore) -> int | None:
        return self._OFFBOARD_LOSS.get(int(params.get("COM_OBL_RC_ACT")), _px4(Px4MainMode.POSCTL))

    def is_manual(self, custom_mode: int) -> bool:
        return custom_mode in self._MANUAL_MODES

    def arm_denied_text(self, reason: ArmRefusal) -> str:
        return f"Arming denied: {reason.value}"

    def behaviour(self, custom_mode: int) -> Behaviour | None:
        return self._BEHAVIOUR.get(custom_mode)

    def mode_name(self, custom_mode: int) -> str:
        main, sub = px4_split_custom_mode(custom_mode)
        try:
            name = Px4MainMode(main).name
            return f"{name}_{Px4SubMode(sub).name}" if main == Px4MainMode.AUTO else name
        except ValueError:
            return f"MODE({main},{sub})"

    def base_mode_flags(self, custom_mode: int) -> int:
        main, _ = px4_split_custom_mode(custom_mode)
        if main in (Px4MainMode.AUTO, Px4MainMode.OFFBOARD):
            return _AUTO
        if main == Px4MainMode.POSCTL:
            return _MANUAL | _F.MAV_MODE_FLAG_GUIDED_ENABLED
        if main == Px4MainMode.ACRO:
            return _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        return _MANUAL

    def needs_position(self, custom_mode: int) -> bool:
        return custom_mode not in self._NO_POSITION

    def can_arm_in(self, custom_mode: int) -> bool:
        return custom_mode in self._BEHAVIOUR and custom_mode not in self._NOT_ARMABLE

    def decode_set_mode(self, base_mode: float, p2: float, p3: float) -> ModeRequest:
        base = finite_int(base_mode) or 0
        if base & _F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            main, sub = finite_int(p2) or 0, finite_int(p3) or 0
            if main == Px4MainMode.AUTO:
                sub = sub if sub > 0 else Px4SubMode.MISSION
                mode = (sub << 24) | (main << 16)
                return ModeRequest(custom_mode=mode) if mode in self._BEHAVIOUR else ModeRequest(
                    Outcome.REFUSED)
            mode = main << 16
            # Commander answers ACCEPTED without a change for an unknown main mode.
            return ModeRequest(custom_mode=mode if mode in self._BEHAVIOUR else None)
        if base & _F.MAV_MODE_FLAG_AUTO_ENABLED:
            return ModeRequest(custom_mode=_px4(Px4MainMode.AUTO, Px4SubMode.MISSION))
        if base & _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
            if base & _F.MAV_MODE_FLAG_GUIDED_ENABLED:
                return ModeRequest(custom_mode=_px4(Px4MainMode.POSCTL))
            if base & _F.MAV_MODE_FLAG_STABILIZE_ENABLED:
                return ModeRequest(custom_mode=_px4(Px4MainMode.STABILIZED))
            return ModeRequest(custom_mode=_px4(Px4MainMode.MANUAL))
        return ModeRequest()

    def mode_for(self, behaviour: Behaviour) -> int:
        return {Behaviour.HOVER: self._HOLD,
                Behaviour.LAND: _px4(Px4MainMode.AUTO, Px4SubMode.LAND),
                Behaviour.RTL: _px4(Px4MainMode.AUTO, Px4SubMode.RTL),
                Behaviour.GUIDED: _px4(Px4MainMode.OFFBOARD),
                Behaviour.TAKEOFF: _px4(Px4MainMode.AUTO, Px4SubMode.TAKEOFF)}[behaviour]

    def limits(self, params: ParamStore) -> GuidanceLimits:
        return GuidanceLimits(
            cruise_m_s=params.get("MPC_XY_CRUISE"), takeoff_up_m_s=params.get("MPC_TKO_SPEED"),
            land_fast_m_s=params.get("MPC_Z_VEL_MAX_DN"),
            land_slow_m_s=params.get("MPC_LAND_SPEED"),
            land_slow_below_m=params.get("MPC_LAND_ALT1"),
            rtl_alt_m=params.get("RTL_RETURN_ALT"), setpoint_liftoff=True)

    # The integrator authority that, with SIH_KDV, reproduces real PX4 flying SIH on
    # velocity setpoints (../shared/px4, measured): a 5 m/s step at 3.4 m/s after 1.5 s and
    # ~4.5 m/s after 10 s; a 4.95 m/s velocity turning at 0.33 rad/s flown at 3.6-3.7 m/s
    # on a 9-11 m circle instead of 15 m (tests/sitl_mock/test_mock_realism.py)
    _VEL_I_MAX = 4.5

    def airframe(self, params: ParamStore) -> Airframe:
        return Airframe(max_speed_h=params.get("MPC_XY_VEL_MAX"),
                        max_speed_up=params.get("MPC_Z_VEL_MAX_UP"),
                        max_speed_down=params.get("MPC_Z_VEL_MAX_DN"),
                        vel_p=params.get("MPC_XY_VEL_P_ACC"), vel_i=params.get("MPC_XY_VEL_I_ACC"),
                        vel_i_max=self._VEL_I_MAX, drag=params.get("SIH_KDV"))

    def guided_velocity_timeout(self, params: ParamStore) -> float | None:
        return None

    def offboard_loss_timeout(self, params: ParamStore) -> float | None:
        return params.get("COM_OF_LOSS_T")

    def disarm_delay(self, params: ParamStore, behaviour: Behaviour, has_flown: bool) -> float:
        return params.get("COM_DISARM_LAND" if has_flown else "COM_DISARM_PRFLT")

    def battery_level(self, params: ParamStore, fraction: float, volts: float) -> ChargeLevel:
        if fraction < params.get("BAT_EMERGEN_THR"):
            return ChargeLevel.EMERGENCY
        if fraction < params.get("BAT_CRIT_THR"):
            return ChargeLevel.CRITICAL
        if fraction < params.get("BAT_LOW_THR"):
            return ChargeLevel.LOW
        return ChargeLevel.OK

    def battery_failsafe(self, params: ParamStore, level: ChargeLevel) -> Behaviour | None:
        action = int(params.get("COM_LOW_BAT_ACT"))
        if level in (ChargeLevel.CRITICAL, ChargeLevel.EMERGENCY) and action == 2:
            return Behaviour.LAND
        if action == 3:
            return {ChargeLevel.CRITICAL: Behaviour.RTL,
                    ChargeLevel.EMERGENCY: Behaviour.LAND}.get(level)
        return None
