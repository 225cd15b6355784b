"""What the vehicle links need to know of one autopilot, as one object (a profile).

Both adapters (pymavlink for ArduCopter and PX4, MAVSDK for PX4) ask a profile instead of
branching on the autopilot: its flight-mode numbers both ways, the failsafe parameters
that stop the drone when the agent dies, the shape of its take-off command, what it needs
before it arms, and its quirks (PX4 strands itself in OFFBOARD after a landing and takes
OFFBOARD only once setpoints arrive). Pure data and arithmetic: no pymavlink, no I/O.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import ClassVar

from swarmctl.vehicle.settings import LinkOptions
from swarmctl.vehicle.types import Autopilot, FlightMode, LossHold, NotReady

CUSTOM_MODE_ENABLED = 1.0  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, DO_SET_MODE param1
NAN = float("nan")


class ParamType(enum.IntEnum):
    """MAV_PARAM_TYPE of the parameters used here."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True, slots=True)
class FailsafeParam:
    """An autopilot parameter this controller relies on when it dies, and the value wanted."""

    name: str
    value: float
    ptype: ParamType
    why: str


class Profile:
    """One autopilot; the subclasses fill in the tables and override the quirks."""

    autopilot: Autopilot
    mav_autopilot: int  # MAV_AUTOPILOT in its heartbeat
    title: str  # for messages: "ArduCopter", "PX4"
    # the modes the link asks for when it wants one: GUIDED, HOLD, LAND, RTL
    requests: ClassVar[dict[FlightMode, int]]
    # MAVLink messages it must be asked for beyond the common ones: (message id, Hz)
    extra_streams: tuple[tuple[int, float], ...] = ()
    arm_mode: FlightMode | None = None  # arms (and takes off) only in this mode
    stream_before_guided_s: float = 0.0  # setpoints this long before asking for GUIDED
    bytewise_params: bool = False  # integer parameters travel as their bytes in the float

    def decode_mode(self, custom_mode: int) -> FlightMode:
        """The heartbeat's custom_mode as a FlightMode."""
        raise NotImplementedError

    def request(self, mode: FlightMode) -> int:
        """The custom mode the link asks for to get ``mode``."""
        return self.requests[mode]

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 for a custom mode (base flag, then the numbers)."""
        return CUSTOM_MODE_ENABLED, float(custom_mode), 0.0

    def failsafe_params(self, options: LinkOptions) -> list[FailsafeParam]:
        """What a dead controller leaves to the autopilot: stop within a second, hover."""
        return []

    def loss_hold(self, options: LinkOptions) -> LossHold | None:
        """Where a silent setpoint stream leaves the vehicle, if out of velocity control
        (None: it stays there, as ArduCopter's GUIDED, which only stops)."""
        return None

    def takeoff_params(self, altitude_m: float, ground_amsl_m: float | None) -> tuple[float, ...]:
        """MAV_CMD_NAV_TAKEOFF params 1-7 to climb ``altitude_m`` above where it stands
        (``ground_amsl_m``: its altitude now, None while unknown)."""
        raise NotImplementedError

    def position_estimate(self, ekf_flags: int | None) -> bool:
        """Its estimator has the absolute position arming needs (``ekf_flags``: the last
        EKF_STATUS_REPORT's, None before one); True where the pre-arm bit covers it."""
        return True

    def stranded(self, armed: bool, mode: FlightMode, streaming: bool) -> bool:
        """Disarmed in a mode it cannot arm in without help (PX4 after a landing): the link
        puts it in HOLD first."""
        return False


def need_position(ground_amsl_m: float | None) -> float:
    if ground_amsl_m is None:
        raise NotReady("takeoff: no position yet")
    return ground_amsl_m
