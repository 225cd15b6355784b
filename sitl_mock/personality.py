"""What differs between ArduCopter and PX4, gathered in one strategy object per autopilot.

The autopilot core only asks this interface; ardupilot.py and px4.py answer it with what
the real firmware does (mode numbers and flags, which modes need a position fix or allow
arming, ACK codes of a refusal, magic force values, parameter names, defaults, timeouts).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.battery import ChargeLevel
from sitl_mock.guidance import GuidanceLimits
from sitl_mock.kinematics import Airframe
from sitl_mock.modes import Behaviour, Personality
from sitl_mock.params import ParamDef, ParamEncoding, ParamStore

_F = mavlink  # flag and enum constants
CAPABILITIES = (
    _F.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | _F.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | _F.MAV_PROTOCOL_CAPABILITY_MISSION_INT | _F.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _F.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | _F.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | _F.MAV_PROTOCOL_CAPABILITY_MAVLINK2)  # plus the parameter encoding of each autopilot


class ArmRefusal(Enum):
    """Why the pre-arm checks fail (each personality words it as its firmware does)."""

    MODE = "mode not armable"
    POSITION = "no position estimate"
    OFFBOARD_SIGNAL = "offboard signal lost"
    BATTERY = "battery critical"


class Outcome(Enum):
    """Domain result of a request; each personality maps it to a MAV_RESULT."""

    ACCEPTED = "accepted"
    REFUSED = "refused"  # checks failed now (e.g. no GPS, flying)
    DENIED = "denied"  # invalid parameters
    UNSUPPORTED = "unsupported"


@dataclass(frozen=True, slots=True)
class ModeRequest:
    """Decoded DO_SET_MODE: either an immediate result or a mode to switch to."""

    outcome: Outcome | None = None
    custom_mode: int | None = None


_MSG = mavlink
DEFAULT_RATES_HZ: dict[int, float] = {
    _MSG.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _MSG.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    _MSG.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    _MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    _MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
    _MSG.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    _MSG.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    _MSG.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    _MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    _MSG.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}


class AutopilotRules(ABC):
    """Personality strategy: the answers the autopilot core needs."""

    personality: Personality
    autopilot_type: int
    param_encoding: ParamEncoding
    capabilities: int
    flight_sw_version: int
    setpoint_liftoff: bool  # may external setpoints lift the vehicle off the ground?
    force_arm_magic: float | None  # None: checks always run for MAVLink arming (PX4)
    force_disarm_magic: float = 21196.0
    sends_position_without_gps: bool
    reverts_mode_on_disarm: bool  # PX4 returns to the last armable user mode on disarm
    needs_setpoint_stream: bool  # PX4 OFFBOARD entry needs setpoints already streaming
    ekf_settle_s: float  # from boot until the EKF uses GPS (mock default, shorter than real)
    checks_modes_disarmed: bool  # mode requirements apply on the ground too (PX4, not Copter)
    reports_ekf_status: bool  # sends EKF_STATUS_REPORT (ArduPilot)
    nan_setpoint_is_unset: bool  # a NaN setpoint field means "not given" (PX4), not a type-mask bit
    ekf_ready_text: str  # what the autopilot says when its position estimate is usable

    def __init__(self) -> None:
        self.default_rates_hz = dict(DEFAULT_RATES_HZ)
        if self.reports_ekf_status:
            self.default_rates_hz[mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT] = 1.0

    def result(self, outcome: Outcome) -> int:
        """MAV_RESULT for a domain outcome."""
        return {
            Outcome.ACCEPTED: _F.MAV_RESULT_ACCEPTED,
            Outcome.REFUSED: self.refused_result,
            Outcome.DENIED: _F.MAV_RESULT_DENIED,
            Outcome.UNSUPPORTED: _F.MAV_RESULT_UNSUPPORTED,
        }[outcome]

    @property
    @abstractmethod
    def refused_result(self) -> int:
        """MAV_RESULT the firmware sends when checks refuse a command."""

    @abstractmethod
    def param_defs(self, sysid: int) -> list[ParamDef]:
        """Parameters this autopilot exposes."""

    @property
    @abstractmethod
    def initial_mode(self) -> int:
        """custom_mode after boot."""

    @abstractmethod
    def behaviour(self, custom_mode: int) -> Behaviour | None:
        """Behaviour of a mode; None for a mode number this autopilot does not have."""

    @abstractmethod
    def mode_name(self, custom_mode: int) -> str:
        """Human-readable mode name."""

    @abstractmethod
    def base_mode_flags(self, custom_mode: int) -> int:
        """HEARTBEAT.base_mode bits of a mode (CUSTOM_MODE_ENABLED and ARMED added by caller)."""

    @abstractmethod
    def needs_position(self, custom_mode: int) -> bool:
        """Does the mode require a global position estimate?"""

    @abstractmethod
    def can_arm_in(self, custom_mode: int) -> bool:
        """May the vehicle be armed in this mode?"""

    @abstractmethod
    def arm_denied_text(self, reason: ArmRefusal) -> str:
        """The STATUSTEXT of a refused arm, as the firmware words it."""

    def offboard_loss_mode(self, params: ParamStore) -> int | None:
        """custom_mode after offboard loss (PX4 COM_OBL_RC_ACT); None: no such failsafe."""
        return None

    def is_manual(self, custom_mode: int) -> bool:
        """A stick mode a failsafe may choose, in which (the mock having no RC) the vehicle
        sinks at landing speed until it lands, as real PX4 does (../shared/px4)."""
        return False

    @abstractmethod
    def decode_set_mode(self, base_mode: float, p2: float, p3: float) -> ModeRequest:
        """Interpret DO_SET_MODE params 1-3 like the firmware does."""

    @abstractmethod
    def mode_for(self, behaviour: Behaviour) -> int:
        """custom_mode the firmware uses for a behaviour it switches to by itself."""

    @abstractmethod
    def limits(self, params: ParamStore) -> GuidanceLimits:
        """Speeds of the automatic behaviours."""

    @abstractmethod
    def airframe(self, params: ParamStore) -> Airframe:
        """Airframe limits (velocity clamps from the speed parameters)."""

    @abstractmethod
    def guided_velocity_timeout(self, params: ParamStore) -> float | None:
        """Seconds after which a velocity setpoint expires (ArduCopter GUID_TIMEOUT)."""

    @abstractmethod
    def offboard_loss_timeout(self, params: ParamStore) -> float | None:
        """Seconds of setpoint silence after which OFFBOARD fails over (PX4 COM_OF_LOSS_T)."""

    @abstractmethod
    def disarm_delay(self, params: ParamStore, behaviour: Behaviour, has_flown: bool) -> float:
        """Seconds on the ground after which an armed vehicle disarms itself."""

    @abstractmethod
    def battery_level(self, params: ParamStore, fraction: float, volts: float) -> ChargeLevel:
        """Charge level as this autopilot classifies it."""

    @abstractmethod
    def battery_failsafe(self, params: ParamStore, level: ChargeLevel) -> Behaviour | None:
        """Behaviour the battery failsafe switches to at ``level`` (None: warn only)."""


def finite_int(value: float) -> int | None:
    return int(value) if math.isfinite(value) and abs(value) < 2**31 else None
