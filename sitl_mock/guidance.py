"""Behaviour -> kinematic command: hover, guided, takeoff, land and RTL, as pure functions.

The autopilot owns a :class:`NavState` (what the current mode is doing, and where to);
:func:`guide` turns it and the truth state into the next :class:`KinCommand`. Keeping this
out of the autopilot class lets the behaviours be tested step by step without a protocol.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum

from sitl_mock.kinematics import ZERO3, KinCommand, KinState, Motion, Vec3
from sitl_mock.modes import Behaviour

_REACHED_M = 0.3  # altitude/position tolerance that ends a takeoff or an RTL leg
_STOPPED_M_S = 0.3  # speed below which a braking vehicle captures its hold point
_BELOW_GROUND_M = 1.0  # land target lies this far below the ground: descend until touchdown


class RtlPhase(Enum):
    """Legs of a return to launch."""

    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"


class NavEvent(Enum):
    """Things guidance reports back to the autopilot."""

    TAKEOFF_DONE = "takeoff_done"


@dataclass(frozen=True, slots=True)
class GuidanceLimits:
    """Speeds of the automatic behaviours (from the personality's parameters)."""

    cruise_m_s: float = 5.0
    takeoff_up_m_s: float = 1.5
    land_fast_m_s: float = 1.5
    land_slow_m_s: float = 0.7
    land_slow_below_m: float = 10.0
    rtl_alt_m: float = 15.0
    setpoint_liftoff: bool = True


@dataclass(frozen=True, slots=True)
class NavState:
    """What the current behaviour is doing; replaced (never mutated) as it progresses."""

    behaviour: Behaviour = Behaviour.HOVER
    hold: Vec3 | None = None
    target: Vec3 | None = None
    velocity: Vec3 | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    rtl_phase: RtlPhase = RtlPhase.CLIMB
    speed_h: float | None = None
    liftoff: bool = False
    accel: Vec3 | None = None  # acceleration feed-forward that came with the velocity
    sink: bool = False  # a failsafe chose a stick mode with no RC: sink at landing speed


def enter(behaviour: Behaviour, kin: KinState, limits: GuidanceLimits,
          takeoff_alt_m: float | None = None) -> NavState:
    """Initial navigation state when a mode with ``behaviour`` starts now."""
    n, e, _ = kin.pos
    if behaviour is Behaviour.TAKEOFF:
        alt = max(takeoff_alt_m if takeoff_alt_m is not None else 2.5, kin.altitude_m)
        return NavState(behaviour, target=(n, e, -alt), liftoff=True)
    if behaviour is Behaviour.LAND:
        return NavState(behaviour, target=(n, e, _BELOW_GROUND_M))
    if behaviour is Behaviour.RTL:
        alt = max(limits.rtl_alt_m, kin.altitude_m)
        return NavState(behaviour, target=(n, e, -alt), rtl_phase=RtlPhase.CLIMB)
    return NavState(behaviour)


def _hover(nav: NavState, kin: KinState, limits: GuidanceLimits) -> tuple[KinCommand, NavState]:
    """Brake to a stop, then hold where stopped (or fly to ``nav.hold`` if one was given);
    with ``sink``, hold the horizontal position and descend at landing speed."""
    if nav.sink:
        if nav.hold is None:
            nav = replace(nav, hold=kin.pos)
        assert nav.hold is not None
        target = (nav.hold[0], nav.hold[1], _BELOW_GROUND_M)
        return KinCommand(Motion.POSITION, pos=target, speed_h=limits.cruise_m_s,
                          speed_down=limits.land_slow_m_s), nav
    if nav.hold is None:
        speed = math.sqrt(sum(v * v for v in kin.vel))
        if speed > _STOPPED_M_S and not kin.on_ground:
            return KinCommand(Motion.VELOCITY, vel=ZERO3, yaw=kin.yaw), nav
        nav = replace(nav, hold=kin.pos)
    assert nav.hold is not None
    speed_h = nav.speed_h if nav.speed_h is not None else limits.cruise_m_s
    return KinCommand(Motion.POSITION, pos=nav.hold, yaw=nav.yaw, speed_h=speed_h), nav


def _guided(nav: NavState, kin: KinState, limits: GuidanceLimits) -> tuple[KinCommand, NavState]:
    if kin.on_ground and not (limits.setpoint_liftoff or nav.liftoff):
        return KinCommand(Motion.VELOCITY, vel=ZERO3), nav
    if nav.liftoff and not kin.on_ground and (
            nav.target is None or abs(kin.pos[2] - nav.target[2]) < _REACHED_M):
        nav = replace(nav, liftoff=False)  # a GUIDED takeoff is complete
    if nav.velocity is not None:
        return KinCommand(Motion.VELOCITY, vel=nav.velocity, yaw=nav.yaw,
                          yaw_rate=nav.yaw_rate, acc_ff=nav.accel or ZERO3), nav
    if nav.target is not None:
        speed = nav.speed_h if nav.speed_h is not None else math.inf
        up = limits.takeoff_up_m_s if nav.liftoff else math.inf
        return KinCommand(Motion.POSITION, pos=nav.target, yaw=nav.yaw, yaw_rate=nav.yaw_rate,
                          speed_h=speed, speed_up=up), nav
    return _hover(nav, kin, limits)


def _land_speed(kin: KinState, limits: GuidanceLimits) -> float:
    if kin.altitude_m > limits.land_slow_below_m:
        return limits.land_fast_m_s
    return limits.land_slow_m_s


def _land(nav: NavState, kin: KinState, limits: GuidanceLimits) -> KinCommand:
    assert nav.target is not None
    return KinCommand(Motion.POSITION, pos=nav.target, speed_h=limits.cruise_m_s,
                      speed_down=_land_speed(kin, limits))


def _rtl(nav: NavState, kin: KinState, limits: GuidanceLimits,
         home: Vec3) -> tuple[KinCommand, NavState]:
    assert nav.target is not None
    if nav.rtl_phase is RtlPhase.CLIMB and abs(kin.pos[2] - nav.target[2]) < _REACHED_M:
        nav = replace(nav, rtl_phase=RtlPhase.RETURN, target=(home[0], home[1], nav.target[2]))
    if nav.rtl_phase is RtlPhase.RETURN:
        dist = math.hypot(kin.pos[0] - nav.target[0], kin.pos[1] - nav.target[1])
        if dist < _REACHED_M and math.hypot(kin.vel[0], kin.vel[1]) < _STOPPED_M_S:
            nav = replace(nav, rtl_phase=RtlPhase.DESCEND,
                          target=(nav.target[0], nav.target[1], _BELOW_GROUND_M))
    if nav.rtl_phase is RtlPhase.DESCEND:
        return _land(nav, kin, limits), nav
    assert nav.target is not None
    return KinCommand(Motion.POSITION, pos=nav.target, speed_h=limits.cruise_m_s), nav


def guide(nav: NavState, kin: KinState, limits: GuidanceLimits,
          home: Vec3 = ZERO3) -> tuple[KinCommand, NavState, NavEvent | None]:
    """Next kinematic command for an armed vehicle; ``home`` is in the vehicle's NED frame."""
    behaviour = nav.behaviour
    if behaviour is Behaviour.GUIDED:
        cmd, nav = _guided(nav, kin, limits)
        return cmd, nav, None
    if behaviour is Behaviour.TAKEOFF:
        assert nav.target is not None
        if not kin.on_ground and abs(kin.pos[2] - nav.target[2]) < _REACHED_M:
            return KinCommand(Motion.POSITION, pos=nav.target), nav, NavEvent.TAKEOFF_DONE
        return KinCommand(Motion.POSITION, pos=nav.target,
                          speed_up=limits.takeoff_up_m_s), nav, None
    if behaviour is Behaviour.LAND:
        return _land(nav, kin, limits), nav, None
    if behaviour is Behaviour.RTL:
        cmd, nav = _rtl(nav, kin, limits, home)
        return cmd, nav, None
    cmd, nav = _hover(nav, kin, limits)
    return cmd, nav, None
