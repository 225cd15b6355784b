"""One simulated autopilot: arming, modes, setpoints, failsafes and the physics tick.

This is the domain model. It knows nothing of sockets or MAVLink framing; requests come
in as method calls that return an :class:`Outcome`, time comes in as ``now`` arguments
(seconds on the fleet's injected clock), and what the vehicle wants to say to the ground
station (STATUSTEXT) is queued in :attr:`Autopilot.texts` for the protocol layer.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import battery as bat
from sitl_mock.guidance import GuidanceLimits, NavEvent, NavState, enter, guide
from sitl_mock.kinematics import ZERO3, Airframe, KinCommand, KinState, Motion, Vec3, step
from sitl_mock.modes import Behaviour
from sitl_mock.params import ParamStore
from sitl_mock.personality import ArmRefusal, AutopilotRules, Outcome

Geodetic = tuple[float, float, float]  # latitude deg, longitude deg, altitude m AMSL

# PX4 OFFBOARD entry needs a live setpoint stream. Commander (offboardCheck.cpp) only asks
# that the newest setpoint be younger than COM_OF_LOSS_T (1 s); the mock asks for 0.5 s,
# the "> 2 Hz" of PX4's offboard docs. One fresh setpoint is enough, as on PX4: MAVSDK
# sends exactly one right before Offboard.start().
_STREAM_FRESH_S = 0.5
_SEV_INFO = mavlink.MAV_SEVERITY_INFO
_SEV_WARNING = mavlink.MAV_SEVERITY_WARNING
_SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL


@dataclass(slots=True)
class Counters:
    """Per-vehicle protocol statistics (malformed input is counted, never fatal)."""

    rx_packets: int = 0
    rx_bad: int = 0
    rx_unknown: int = 0
    rx_ignored: int = 0
    commands_unsupported: int = 0
    setpoints_ignored: int = 0
    tx_packets: int = 0
    setpoints: int = 0  # valid position/velocity setpoints received
    max_setpoint_speed_h: float = 0.0  # fastest horizontal velocity setpoint received, m/s


@dataclass(slots=True)
class VehicleFaults:
    """Vehicle-side faults (link faults live in the server)."""

    gps_lost: bool = False
    wind: Vec3 = ZERO3


@dataclass(slots=True)
class _Cache:
    version: int = -1
    limits: GuidanceLimits = field(default_factory=GuidanceLimits)
    airframe: Airframe = field(default_factory=Airframe)


class Autopilot:
    """State machine of one vehicle under a personality's rules."""

    def __init__(self, sysid: int, rules: AutopilotRules, origin: Geodetic, now: float,
                 battery_spec: bat.BatterySpec | None = None,
                 ekf_settle_s: float | None = None) -> None:
        """``ekf_settle_s``: boot until the position estimate is usable (None: the
        personality's default; 0: at once)."""
        self.sysid = sysid
        self.rules = rules
        self.origin = origin  # EKF origin: the spawn point, different for every vehicle
        self.home_ned: Vec3 = ZERO3
        self.boot_time = now
        self.params = ParamStore(rules.param_defs(sysid), rules.param_encoding)
        self.kin = KinState()
        self.armed = False
        self.has_flown = False
        self.custom_mode = rules.initial_mode
        self.nav = NavState(self._behaviour())
        self.battery_spec = battery_spec or bat.BatterySpec()
        self.battery = bat.BatteryState()
        self.charge_level = bat.ChargeLevel.OK
        self.faults = VehicleFaults()
        self.failsafe: str | None = None
        self.counters = Counters()
        self.texts: deque[tuple[int, str]] = deque(maxlen=16)
        self.geo: Geodetic = origin  # set by the fleet every tick (pymap3d, vectorised)
        self.noise_ned: Vec3 = ZERO3
        self.gcs_sysid: int | None = None
        self._ground_since: float | None = now
        self._velocity_setpoint_at: float | None = None
        self._last_setpoint_at: float | None = None
        self._mode_after_disarm = self.custom_mode
        self._cache = _Cache()
        self._home_geo: tuple[Vec3, Geodetic] = (ZERO3, origin)
        settle = rules.ekf_settle_s if ekf_settle_s is None else ekf_settle_s
        self.ekf_ready_at = now + settle
        self.ekf_ready = settle <= 0  # the EKF uses GPS: a position estimate exists

    # ------------------------------------------------------------------ queries
    def _behaviour(self) -> Behaviour:
        return self.rules.behaviour(self.custom_mode) or Behaviour.HOVER

    @property
    def behaviour(self) -> Behaviour:
        """Behaviour of the current mode."""
        return self._behaviour()

    @property
    def gps_ok(self) -> bool:
        """The GPS has a 3D fix (it comes before the EKF can use it)."""
        return not self.faults.gps_lost

    @property
    def position_ok(self) -> bool:
        """A global position estimate exists: a GPS fix the EKF has settled on."""
        return self.ekf_ready and not self.faults.gps_lost

    @property
    def limits(self) -> GuidanceLimits:
        self._refresh_cache()
        return self._cache.limits

    @property
    def airframe(self) -> Airframe:
        self._refresh_cache()
        return self._cache.airframe

    def _refresh_cache(self) -> None:
        if self._cache.version != self.params.version:
            self._cache = _Cache(self.params.version, self.rules.limits(self.params),
                                 self.rules.airframe(self.params))

    def time_boot_ms(self, now: float) -> int:
        return int((now - self.boot_time) * 1000.0) & 0xFFFFFFFF

    def battery_fraction(self) -> float:
        return bat.remaining(self.battery, self.battery_spec)

    def battery_volts(self) -> float:
        return bat.voltage(self.battery, self.battery_spec)

    def prearm_failure(self, now: float) -> ArmRefusal | None:
        """Why the vehicle may not arm now in its current mode (the SYS_STATUS pre-arm bit
        of both firmwares is for the current mode), or None when the checks pass."""
        if not self.rules.can_arm_in(self.custom_mode):
            return ArmRefusal.MODE
        if self.rules.needs_position(self.custom_mode) and not self.position_ok:
            return ArmRefusal.POSITION
        if (self.rules.needs_setpoint_stream and self._behaviour() is Behaviour.GUIDED
                and not self.setpoints_streaming(now)):
            return ArmRefusal.OFFBOARD_SIGNAL  # PX4 back in OFFBOARD after a landing
        if self.battery.failed or self.charge_level >= bat.ChargeLevel.CRITICAL:
            return ArmRefusal.BATTERY
        return None

    def setpoints_streaming(self, now: float) -> bool:
        """PX4's OFFBOARD entry condition: the newest valid setpoint is at most 0.5 s old."""
        last = self._last_setpoint_at
        return last is not None and now - last <= _STREAM_FRESH_S

    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for the ground station."""
        self.texts.append((severity, text[:50]))

    # ------------------------------------------------------------------ requests
    def arm(self, now: float, force: bool = False) -> Outcome:
        """Arm (idempotent). ``force`` skips the pre-arm checks where the firmware allows it."""
        if self.armed:
            return Outcome.ACCEPTED
        reason = None if force else self.prearm_failure(now)
        if reason is not None:
            self.say(_SEV_CRITICAL, self.rules.arm_denied_text(reason))
            return Outcome.REFUSED
        self.armed, self.has_flown = True, False
        self._ground_since = now if self.kin.on_ground else None
        self.home_ned = self.kin.pos  # both firmwares set home at arming
        if self.nav.behaviour is not Behaviour.TAKEOFF:  # keep a pending takeoff target
            self.nav = enter(self._behaviour(), self.kin, self.limits)
        self.say(_SEV_INFO, "Armed by external command")
        return Outcome.ACCEPTED

    def disarm(self, now: float, force: bool = False, reason: str = "external command") -> Outcome:
        """Disarm (idempotent); refused in the air unless forced."""
        if not self.armed:
            return Outcome.ACCEPTED
        if not force and not self.kin.on_ground:
            self.say(_SEV_CRITICAL, "Disarming denied: not landed")
            return Outcome.REFUSED
        self.armed = False
        self._velocity_setpoint_at = None
        if self.rules.reverts_mode_on_disarm:
            self.custom_mode = self._mode_after_disarm
        self.nav = enter(self._behaviour(), self.kin, self.limits)
        self.say(_SEV_INFO, f"Disarmed by {reason}")
        return Outcome.ACCEPTED

    def set_mode(self, custom_mode: int, now: float, takeoff_alt_m: float | None = None,
                 checks: bool = True) -> Outcome:
        """Switch mode as the firmware would; same mode again is a no-op.

        ``takeoff_alt_m`` (above the origin) is used by TAKEOFF modes; ``checks=False`` is
        for the autopilot's own failsafe switches.
        """
        behaviour = self.rules.behaviour(custom_mode)
        if behaviour is None:
            return Outcome.REFUSED
        if custom_mode == self.custom_mode and takeoff_alt_m is None:
            return Outcome.ACCEPTED
        if checks:
            position_checked = self.armed or self.rules.checks_modes_disarmed
            if (position_checked and self.rules.needs_position(custom_mode)
                    and not self.position_ok):
                self.say(_SEV_CRITICAL, "Mode change failed: no position estimate")
                return Outcome.REFUSED
            if behaviour is Behaviour.MISSION:
                self.say(_SEV_CRITICAL, "Mode change failed: no mission")
                return Outcome.REFUSED
            if (behaviour is Behaviour.GUIDED and self.rules.needs_setpoint_stream
                    and not self.setpoints_streaming(now)):
                self.say(_SEV_CRITICAL, "Switching to Offboard is currently not available")
                return Outcome.REFUSED
            self.failsafe = None
        self.custom_mode = custom_mode
        if self.rules.can_arm_in(custom_mode) and behaviour is not Behaviour.TAKEOFF:
            self._mode_after_disarm = custom_mode
        if behaviour is Behaviour.TAKEOFF and takeoff_alt_m is None:
            takeoff_alt_m = self._default_takeoff_alt()
        self.nav = enter(behaviour, self.kin, self.limits, takeoff_alt_m)
        self._velocity_setpoint_at = None
        return Outcome.ACCEPTED

    def _default_takeoff_alt(self) -> float:
        """Takeoff altitude above the origin: home plus MIS_TAKEOFF_ALT (PX4's default)."""
        rel = self.params.get("MIS_TAKEOFF_ALT") if "MIS_TAKEOFF_ALT" in self.params else 2.5
        return -self.home_ned[2] + rel

    def set_behaviour(self, behaviour: Behaviour, now: float, checks: bool = True) -> Outcome:
        """Switch to the personality's mode for ``behaviour`` (LAND, RTL, HOVER...)."""
        return self.set_mode(self.rules.mode_for(behaviour), now, checks=checks)

    def guided_takeoff(self, alt_m: float) -> None:
        """ArduCopter GUIDED takeoff: climb to ``alt_m`` above home, then hold there."""
        n, e, _ = self.kin.pos
        target = (n, e, self.home_ned[2] - alt_m)
        self.nav = replace(self.nav, target=target, velocity=None, liftoff=True, hold=None)

    def note_setpoint(self, now: float, vel: Vec3 | None = None) -> None:
        """Record a valid setpoint arrival (PX4 needs the stream even outside OFFBOARD) and
        the fastest horizontal velocity asked for (tests check controllers against it)."""
        self._last_setpoint_at = now
        self.counters.setpoints += 1
        if vel is not None:
            speed = math.hypot(vel[0], vel[1])
            self.counters.max_setpoint_speed_h = max(self.counters.max_setpoint_speed_h, speed)

    def apply_setpoint(self, now: float, pos: Vec3 | None, vel: Vec3 | None,
                       yaw: float | None, yaw_rate: float | None,
                       acc: Vec3 | None = None) -> bool:
        """Follow a decoded setpoint (``acc``: feed-forward with a velocity); False
        (ignored) when not in GUIDED/OFFBOARD."""
        if self._behaviour() is not Behaviour.GUIDED:
            self.counters.setpoints_ignored += 1
            return False
        nav = replace(self.nav, yaw=yaw, yaw_rate=yaw_rate, hold=None)
        if pos is not None:
            self.nav = replace(nav, target=pos, velocity=None, accel=None)
            self._velocity_setpoint_at = None
        elif vel is not None:
            self.nav = replace(nav, velocity=vel, target=None, accel=acc)
            self._velocity_setpoint_at = now
        else:
            self.nav = nav
        return True

    def reposition(self, now: float, target: Vec3, speed_m_s: float | None = None) -> Outcome:
        """Fly to ``target`` (local NED) and hold there: PX4 Hold, ArduCopter GUIDED."""
        if not self.position_ok:
            return Outcome.REFUSED
        behaviour = Behaviour.HOVER if self.rules.needs_setpoint_stream else Behaviour.GUIDED
        outcome = self.set_mode(self.rules.mode_for(behaviour), now, checks=False)
        if outcome is not Outcome.ACCEPTED:
            return outcome
        if self.kin.on_ground:
            return Outcome.ACCEPTED  # both firmwares only reposition in the air
        if behaviour is Behaviour.HOVER:
            self.nav = replace(self.nav, hold=target, speed_h=speed_m_s)
        else:
            self.nav = replace(self.nav, target=target, velocity=None, speed_h=speed_m_s)
        return Outcome.ACCEPTED

    def set_home(self, home_ned: Vec3) -> None:
        self.home_ned = home_ned

    @property
    def home_geo(self) -> Geodetic:
        """Home as latitude, longitude, altitude AMSL (pymap3d, cached per home)."""
        if self._home_geo[0] != self.home_ned:
            lat, lon, alt = pymap3d.ned2geodetic(*self.home_ned, *self.origin)
            self._home_geo = (self.home_ned, (float(lat), float(lon), float(alt)))
        return self._home_geo[1]

    # ------------------------------------------------------------------ tick
    def update(self, now: float, dt: float) -> None:
        """Advance failsafes, guidance, physics and battery by ``dt`` seconds."""
        if not self.ekf_ready and now >= self.ekf_ready_at:
            self.ekf_ready = True
            self.say(_SEV_INFO, self.rules.ekf_ready_text)
        self._check_failsafes(now)
        kin = self.kin
        if self.armed:
            cmd, self.nav, event = guide(self.nav, kin, self.limits, self.home_ned)
            if event is NavEvent.TAKEOFF_DONE:  # PX4: AUTO_TAKEOFF ends in Hold at the target
                target = self.nav.target
                self.set_behaviour(Behaviour.HOVER, now, checks=False)
                self.nav = replace(self.nav, hold=target)
        else:
            cmd = KinCommand(Motion.OFF)
        self.kin = step(kin, cmd, dt, self.airframe, ZERO3 if kin.on_ground else self.faults.wind)
        self._ground_logic(now)
        speed_h = math.hypot(self.kin.vel[0], self.kin.vel[1])
        self.battery = bat.battery_step(self.battery, self.battery_spec, dt, self.armed,
                                        not self.kin.on_ground, speed_h, -self.kin.vel[2])

    def _ground_logic(self, now: float) -> None:
        if not self.kin.on_ground:
            self._ground_since = None
            self.has_flown = self.has_flown or self.armed
            return
        if self._ground_since is None:
            self._ground_since = now
        if self.armed:
            delay = self.rules.disarm_delay(self.params, self._behaviour(), self.has_flown)
            if now - self._ground_since >= delay:
                self.disarm(now, force=True, reason="landing" if self.has_flown else "auto")

    def _check_failsafes(self, now: float) -> None:
        behaviour = self._behaviour()
        timeout = self.rules.guided_velocity_timeout(self.params)
        if (timeout is not None and behaviour is Behaviour.GUIDED
                and self._velocity_setpoint_at is not None
                and now - self._velocity_setpoint_at > timeout):
            self.nav = replace(self.nav, velocity=ZERO3, accel=None)  # stop, stay in GUIDED
            self._velocity_setpoint_at = None
        loss = self.rules.offboard_loss_timeout(self.params)
        last = self._last_setpoint_at
        if (loss is not None and behaviour is Behaviour.GUIDED and self.armed
                and (last is None or now - last > loss)):
            self._offboard_lost(now)
        if (self.armed and not self.kin.on_ground and not self.position_ok
                and self.rules.needs_position(self.custom_mode)):
            self._failsafe(now, "no global position", Behaviour.LAND)
        self._check_battery(now)

    def _offboard_lost(self, now: float) -> None:
        """PX4's offboard-loss failsafe: the mode COM_OBL_RC_ACT names; a stick mode with
        no RC (the mock has none) sinks at landing speed until it lands, as real PX4."""
        mode = self.rules.offboard_loss_mode(self.params)
        if mode is None or not self.position_ok:
            self._failsafe(now, "offboard signal lost", Behaviour.HOVER)
            return
        self.failsafe = "offboard signal lost"
        self.say(_SEV_CRITICAL, "Failsafe: offboard signal lost")
        self.set_mode(mode, now, checks=False)
        if self.rules.is_manual(mode):
            self.nav = replace(self.nav, sink=True)

    def _failsafe(self, now: float, reason: str, behaviour: Behaviour) -> None:
        if behaviour is Behaviour.HOVER and not self.position_ok:
            behaviour = Behaviour.LAND
        self.failsafe = reason
        self.say(_SEV_CRITICAL, f"Failsafe: {reason}")
        self.set_behaviour(behaviour, now, checks=False)

    def _check_battery(self, now: float) -> None:
        level = self.rules.battery_level(self.params, self.battery_fraction(),
                                         self.battery_volts())
        if self.battery.failed:
            level = bat.ChargeLevel.FAILED
        if level <= self.charge_level:
            return
        self.charge_level = level
        self.say(_SEV_CRITICAL if level >= bat.ChargeLevel.CRITICAL else _SEV_WARNING,
                 f"Battery {level.name.lower()}: {self.battery_fraction() * 100:.0f}%")
        failsafe_level = min(level, bat.ChargeLevel.EMERGENCY)
        action = self.rules.battery_failsafe(self.params, failsafe_level)
        if action is None and level is bat.ChargeLevel.FAILED:
            action = Behaviour.LAND
        if (action is not None and self.armed and not self.kin.on_ground
                and self._behaviour() is not Behaviour.LAND):
            self._failsafe(now, f"battery {level.name.lower()}", action)
