"""An in-memory vehicle behind the ``VehicleLink`` interface, for unit tests of its users.

``fake:`` or ``fake:home=E,N&deny=arm,takeoff&silent=1&manual=1&battery=0.2``: home in
the swarm frame (metres), operations to refuse (CommandDenied; ``arm_refusals=N`` refuses
only the first N arms, as an autopilot whose EKF has not settled), ``silent`` for a vehicle
that never sends a heartbeat (NoHeartbeat), ``manual`` for a vehicle that only moves when
the test calls ``step(dt_s)`` (otherwise its own task steps it in real time after
``connect``), and the battery it reports (0..1, default 1; the ``battery`` attribute
changes it later). ``failsafe=unset`` reports the autopilot failsafe parameters as not
set (and refuses to set them); ``px4=1`` returns to GUIDED (OFFBOARD) on disarm, as PX4
does after a landing, and has PX4's offboard-loss Hold as its ``loss_hold`` (the fake
never takes it by itself: ``take_over`` does). The ``failsafe`` and ``rc_link``
attributes are what its telemetry reports; ``take_over(mode, ...)`` is another hand (a
pilot, a second ground station, the autopilot's own failsafe) choosing the mode. It flies
the guarded setpoint exactly (no lag) and climbs at max_climb_m_s.
``cut(True)`` silences it as a lost radio would: not ``healthy``, not ``streaming``, no
telemetry (``latest`` keeps the last snapshot), commands time out; the
vehicle itself keeps flying. ``cut(False)`` brings it back.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator
from urllib.parse import parse_qs

from swarmctl.core.georef import Attitude
from swarmctl.geo import Enu
from swarmctl.vehicle.autopilots.ardupilot import PROFILE as ARDUCOPTER
from swarmctl.vehicle.link import Broadcast, Clock, SetpointGuard
from swarmctl.vehicle.settings import LinkSettings
from swarmctl.vehicle.types import (
    Autopilot,
    CommandDenied,
    CommandTimeout,
    FailsafeCheck,
    FlightMode,
    LandedState,
    LossHold,
    NoHeartbeat,
    Telemetry,
)


class FakeLink:
    def __init__(self, url: str, settings: LinkSettings, clock: Clock) -> None:
        options = {k: v[-1] for k, v in parse_qs(url.partition(":")[2]).items()}
        east, north = (float(v) for v in options.get("home", "0,0").split(","))
        self._deny = set(filter(None, options.get("deny", "").split(",")))
        self.arm_refusals = int(options.get("arm_refusals", "0"))  # the first N arms fail
        self._failsafe_unset = options.get("failsafe", "") == "unset"
        self._px4 = options.get("px4", "0") not in ("0", "")
        self.failsafe, self.rc_link = False, None  # as its telemetry reports them
        self._silent = options.get("silent", "0") not in ("0", "")
        self._manual = options.get("manual", "0") not in ("0", "")
        self.battery = float(options.get("battery", "1"))
        self._cut = False
        self._settings, self._clock = settings, clock
        self._guard = SetpointGuard(settings, clock)
        self._broadcast = Broadcast()
        self.position = Enu(east, north, 0.0)
        self._home = self.position
        self.mode, self.armed, self._connected = FlightMode.HOLD, False, False
        self._climb_to: float | None = None
        self._task: asyncio.Task[None] | None = None
        self._latest: Telemetry | None = None
        self.loss_hold = (
            LossHold(FlightMode.HOLD, settings.offboard_loss_timeout_s) if self._px4 else None
        )
        self.silence_s, self.notice = 0.0, ""

    def take_over(
        self, mode: FlightMode, failsafe: bool = False, notice: str = "", silence_s: float = 0.0
    ) -> None:
        """Someone else puts it in ``mode`` (``failsafe``: the autopilot's own, saying
        ``notice``), after the setpoints were silent ``silence_s``."""
        self.mode, self.failsafe, self.notice, self.silence_s = mode, failsafe, notice, silence_s

    autopilot = Autopilot.OTHER
    system_id = 1

    @property
    def latest(self) -> Telemetry | None:
        return self._latest

    @property
    def healthy(self) -> bool:
        return self._connected and not self._cut

    def cut(self, silent: bool = True) -> None:
        """Lose (``True``) or regain (``False``) the link to the vehicle."""
        self._cut = silent

    def _refuse(self, operation: str) -> None:
        if not self._connected:
            raise CommandTimeout(f"{operation}: not connected")
        if self._cut:
            raise CommandTimeout(f"{operation}: link cut")
        if operation in self._deny:
            raise CommandDenied(operation, "DENIED", "fake vehicle told to refuse")

    async def connect(self, timeout_s: float) -> None:
        if self._silent:
            await asyncio.sleep(timeout_s)
            raise NoHeartbeat(f"no heartbeat within {timeout_s:g} s")
        self._connected = True
        if not self._manual:
            self._task = asyncio.create_task(self._run())
        self.step(0.0)

    async def wait_ready(self, timeout_s: float) -> None:
        self._refuse("wait_ready")

    @property
    def streaming(self) -> bool:
        return self.healthy and self.mode is FlightMode.GUIDED

    async def set_guided(self) -> None:
        self._refuse("set_guided")
        self._guard.reset()
        self.mode, self.failsafe = FlightMode.GUIDED, False

    async def arm(self) -> None:
        self._refuse("arm")
        if self.arm_refusals > 0:
            self.arm_refusals -= 1
            raise CommandDenied("COMPONENT_ARM_DISARM", "FAILED", "Arm: Need Position Estimate")
        self.armed = True

    async def takeoff(self, altitude_m: float) -> None:
        self._refuse("takeoff")
        if not self.armed:
            raise CommandDenied("takeoff", "DENIED", "not armed")
        self._climb_to = altitude_m
        deadline = self._clock() + self._settings.takeoff_timeout_s
        while self.position.up_m < altitude_m - self._settings.altitude_tolerance_m:
            if self._clock() > deadline:
                raise CommandTimeout(f"takeoff to {altitude_m:g} m")
            await asyncio.sleep(0.02)

    def set_velocity_enu(
        self, east: float, north: float, up: float, accel: Enu | None = None
    ) -> None:
        self._guard.set(east, north, up, accel)

    async def ensure_failsafe(self, apply: bool) -> list[FailsafeCheck]:
        """Nothing to set (the fake stops by itself: the guard), unless told to report its
        failsafe as unset (``failsafe=unset``)."""
        self._refuse("ensure_failsafe")
        if self._failsafe_unset:
            wanted = ARDUCOPTER.failsafe_params(self._settings)
            return [FailsafeCheck(p.name, p.value, 3.0, False, "fake: not set") for p in wanted]
        return []

    async def hold(self) -> None:
        self._refuse("hold")
        self.mode = FlightMode.HOLD

    async def land(self) -> None:
        self._refuse("land")
        self.mode, self._climb_to = FlightMode.LAND, 0.0

    async def rtl(self) -> None:
        self._refuse("rtl")
        self.mode, self._climb_to = FlightMode.RTL, self.position.up_m

    async def disarm(self) -> None:
        self._refuse("disarm")
        if self.position.up_m > 0.1:
            raise CommandDenied("disarm", "DENIED", "in the air")
        self.armed = False

    def telemetry(self) -> AsyncIterator[Telemetry]:
        return self._broadcast.stream()

    async def close(self) -> None:
        self._connected = False
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None
        self._broadcast.close()

    def step(self, dt_s: float) -> Telemetry:
        """Advance the vehicle by ``dt_s`` and publish its telemetry (unless cut)."""
        e, n, u = self.position
        ve = vn = vu = 0.0
        if self.armed and self.mode is FlightMode.GUIDED:
            ve, vn, vu = self._guard.current().velocity
        if self.mode is FlightMode.RTL:  # straight home at full speed
            dist = math.hypot(self._home.east_m - e, self._home.north_m - n)
            speed = min(self._settings.max_speed_m_s, dist / max(dt_s, 1e-9))
            if dist > 0:
                ve = speed * (self._home.east_m - e) / dist
                vn = speed * (self._home.north_m - n) / dist
        if self._climb_to is not None:  # a takeoff or landing runs to its end, in any mode
            climb = self._settings.max_climb_m_s
            vu = max(-climb, min(climb, (self._climb_to - u) / max(dt_s, 1e-9)))
        v = Enu(ve, vn, vu)
        self.position = Enu(e + ve * dt_s, n + vn * dt_s, max(0.0, u + vu * dt_s))
        if self._climb_to is not None and abs(self.position.up_m - self._climb_to) < 1e-6:
            self._climb_to = None
            if self.position.up_m < 0.1 and self.mode in (FlightMode.LAND, FlightMode.RTL):
                self.armed = False  # landed: disarms by itself, as autopilots do
                if self._px4:
                    self.mode = FlightMode.GUIDED  # PX4: back to its last mode, OFFBOARD
        landed = LandedState.IN_AIR if self.position.up_m > 0.1 else LandedState.ON_GROUND
        tel = Telemetry(
            time_s=self._clock(),
            position=self.position,
            altitude_rel_m=self.position.up_m,
            velocity=v,
            heading_deg=0.0,
            armed=self.armed,
            mode=self.mode,
            landed=landed,
            battery_remaining=self.battery,
            battery_voltage_v=16.8,
            gps_fix=3,
            satellites=12,
            failsafe=self.failsafe,
            rc_link=self.rc_link,
            attitude=Attitude(0.0, 0.0, 0.0),  # level, facing north (heading 0)
        )
        if not self._cut:
            self._latest = tel
            self._broadcast.publish(tel)
        return tel

    async def _run(self) -> None:
        period = 1.0 / self._settings.telemetry_rate_hz
        last = self._clock()
        while True:
            await asyncio.sleep(period)
            now = self._clock()
            self.step(now - last)
            last = now
