"""PX4 through MAVSDK 4.x (``mavsdk.asyncio``): ``mavsdk:udpout://127.0.0.1:14540``.

MAVSDK re-sends the last offboard setpoint from its own thread, whatever the controller
does. So the setpoint stream runs on a thread of ours too: it sends the guard's value (zero
once the controller is stale) even when the event loop is stuck, and when the process dies
both re-sends die with it and PX4's offboard-loss failsafe (COM_OF_LOSS_T) takes over.

MAVSDK runs as a companion computer (system id 1, component 195), not a ground station.
Every call toward the vehicle has a deadline; plugins are destroyed before their Mavsdk
instance, and only once no call is still running inside them (the native library aborts
the process otherwise).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from mavsdk.asyncio import Autopilot as MavAutopilot
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError, System
from mavsdk.asyncio.plugins import telemetry as mt
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityNedYaw
from mavsdk.exceptions import MavsdkError

from swarmctl.geo import Enu, enu_to_ned, geodetic_to_enu, ned_to_enu
from swarmctl.vehicle.link import Broadcast, Clock, SetpointGuard
from swarmctl.vehicle.types import (
    Autopilot,
    CommandDenied,
    CommandTimeout,
    FlightMode,
    LandedState,
    LinkSettings,
    NoHeartbeat,
    NotReady,
    Telemetry,
    VehicleError,
)

log = logging.getLogger(__name__)
T = TypeVar("T")

_F = mt.FlightMode
MODES = {  # PX4 modes as MAVSDK names them; anything else (READY, FOLLOW_ME) is OTHER
    _F.OFFBOARD: FlightMode.GUIDED,
    _F.HOLD: FlightMode.HOLD,
    _F.TAKEOFF: FlightMode.TAKEOFF,
    _F.LAND: FlightMode.LAND,
    _F.RETURN_TO_LAUNCH: FlightMode.RTL,
    _F.MISSION: FlightMode.MISSION,
    _F.UNKNOWN: FlightMode.UNKNOWN,
    **dict.fromkeys(
        (_F.MANUAL, _F.ALTCTL, _F.POSCTL, _F.ACRO, _F.STABILIZED, _F.RATTITUDE), FlightMode.MANUAL
    ),
}
LANDED = {mt.LandedState[s.name]: s for s in LandedState}  # same names on both sides
# MAVSDK results meaning "nobody answered"; everything else is the vehicle saying no
_NO_ANSWER = {"TIMEOUT", "NO_SYSTEM", "CONNECTION_ERROR"}
# results MAVSDK also gives when the vehicle is silent (a parameter write that timed out)
_AMBIGUOUS = {"UNKNOWN", "PARAMETER_ERROR"}
_SILENT_S = 1.5  # nothing heard for this long: the vehicle is not answering (heartbeat 1 Hz)
_POLL_S = 0.05
_ZERO = Enu(0.0, 0.0, 0.0)


@dataclass(slots=True)
class _State:
    """What the subscriptions last reported (NaN / None when not heard yet)."""

    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan
    alt_rel_m: float = math.nan
    velocity: Enu = _ZERO
    heading_deg: float = math.nan
    armed: bool = False
    mode: FlightMode = FlightMode.UNKNOWN
    landed: LandedState = LandedState.UNKNOWN
    battery_remaining: float = math.nan
    battery_voltage_v: float = math.nan
    gps_fix: int = 0
    satellites: int = 0


class MavsdkLink:
    """One PX4 vehicle behind the ``VehicleLink`` interface, over MAVSDK."""

    autopilot = Autopilot.PX4

    def __init__(self, url: str, settings: LinkSettings, clock: Clock) -> None:
        scheme, _, address = url.partition(":")
        if scheme.lower() != "mavsdk" or "://" not in address:
            raise ValueError(f"MAVSDK connection {url!r}: expected mavsdk:SCHEME://ADDRESS")
        self._url, self._settings, self._clock = address, settings, clock
        self._guard = SetpointGuard(settings, clock)
        self._broadcast = Broadcast()
        self._state = _State()
        self._latest: Telemetry | None = None
        self._position_at = -math.inf
        self._heard_at = -math.inf
        self._connected = False
        self._closed = False
        self._system_id = 0
        self._mavsdk: Mavsdk | None = None
        self._system: System | None = None
        self._telemetry: mt.TelemetryAsync | None = None
        self._action: ActionAsync | None = None
        self._offboard: OffboardAsync | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._inflight: set[asyncio.Future[Any]] = set()
        # setpoint stream: our thread, independent of the event loop (see module docstring)
        self._streaming = threading.Event()
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._mavsdk_resending = False  # MAVSDK repeats a setpoint until offboard.stop()

    # ------------------------------------------------------------------ properties
    @property
    def system_id(self) -> int:
        return self._system_id

    @property
    def latest(self) -> Telemetry | None:
        return self._latest

    @property
    def healthy(self) -> bool:
        """Connected, and positions younger than heartbeat_timeout_s."""
        age = self._clock() - self._position_at
        return self._connected and age <= self._settings.heartbeat_timeout_s

    # ------------------------------------------------------------------ connection
    async def connect(self, timeout_s: float) -> None:
        """Open the connection, wait for a PX4 autopilot, subscribe to telemetry."""
        if self._mavsdk is not None:
            raise VehicleError("MavsdkLink.connect called twice")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(config)
        try:
            await self._call("connect", self._mavsdk.add_any_connection(self._url), timeout_s)
            left = max(0.0, deadline - loop.time())
            found = self._mavsdk.first_autopilot(left)  # None after ``left`` seconds
            system = await self._call("connect", found, left + 1.0)
            if system is None:
                raise CommandTimeout("no autopilot")
            kind = await system.autopilot_type()
            if kind != MavAutopilot.PX4:
                raise VehicleError(
                    f"{self._url}: autopilot is {kind.name}; the MAVSDK adapter flies PX4 only"
                    " (use a pymavlink URL such as udpout:HOST:PORT for ArduPilot)"
                )
        except BaseException as e:
            await self.close()
            if isinstance(e, CommandTimeout):
                raise NoHeartbeat(
                    f"{self._url}: no autopilot heartbeat within {timeout_s:g} s"
                ) from None
            if isinstance(e, MavsdkConnectionError):
                raise VehicleError(f"{self._url}: cannot open the connection: {e}") from e
            raise
        self._system, self._connected = system, True
        self._system_id = await system.get_system_id()
        self._heard_at = self._clock()
        self._telemetry = mt.TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        self._start_subscriptions(self._telemetry, system)
        self._thread = threading.Thread(target=self._stream, name="mavsdk-setpoints", daemon=True)
        self._thread.start()
        await self._set_rates(self._telemetry)

    async def _set_rates(self, tel: mt.TelemetryAsync) -> None:
        """Ask for positions and velocities at telemetry_rate_hz; a refusal is not fatal."""
        rate = self._settings.telemetry_rate_hz
        for name, call in (
            ("position", tel.set_rate_position),
            ("velocity", tel.set_rate_velocity_ned),
        ):
            try:
                await self._call(f"set {name} rate", call(rate))
            except VehicleError as e:
                log.warning("%s: %s (keeping the vehicle's default rate)", self._url, e)

    def _start_subscriptions(self, tel: mt.TelemetryAsync, system: System) -> None:
        s = self._state

        def position(p: mt.Position) -> None:
            s.lat_deg, s.lon_deg = p.latitude_deg, p.longitude_deg
            s.alt_m, s.alt_rel_m = p.absolute_altitude_m, p.relative_altitude_m
            self._position_at = self._clock()
            self._publish()

        def velocity(v: mt.VelocityNed) -> None:
            s.velocity = ned_to_enu(v.north_m_s, v.east_m_s, v.down_m_s)

        def battery(b: mt.Battery) -> None:
            s.battery_remaining = b.remaining_percent / 100.0  # MAVSDK: 0..100, NaN unknown
            s.battery_voltage_v = b.voltage_v

        def gps(g: mt.GpsInfo) -> None:
            s.gps_fix, s.satellites = int(g.fix_type), g.num_satellites

        def connected(up: bool) -> None:
            self._connected = up

        def armed(value: bool) -> None:
            s.armed = value

        def mode(value: mt.FlightMode) -> None:
            s.mode = MODES.get(value, FlightMode.OTHER)

        def landed(value: mt.LandedState) -> None:
            s.landed = LANDED.get(value, LandedState.UNKNOWN)

        def heading(h: mt.Heading) -> None:
            s.heading_deg = h.heading_deg

        follow: list[tuple[Callable[[], AsyncIterator[Any]], Callable[[Any], None]]] = [
            (tel.subscribe_position, position),
            (tel.subscribe_velocity_ned, velocity),
            (tel.subscribe_heading, heading),
            (tel.subscribe_armed, armed),
            (tel.subscribe_flight_mode, mode),
            (tel.subscribe_landed_state, landed),
            (tel.subscribe_battery, battery),
            (tel.subscribe_gps_info, gps),
        ]
        subscriptions = [self._follow(sub, apply) for sub, apply in follow]
        subscriptions.append(self._follow(system.is_connected_state, connected, heard=False))
        for subscription in subscriptions:
            task = asyncio.create_task(subscription)
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _follow(
        self,
        subscribe: Callable[[], AsyncIterator[Any]],
        apply: Callable[[Any], None],
        heard: bool = True,
    ) -> None:
        try:
            async for item in subscribe():
                if heard:  # the vehicle spoke (the connection state is MAVSDK speaking)
                    self._heard_at = self._clock()
                apply(item)
        except (MavsdkError, RuntimeError) as e:  # ends this subscription, never the link
            log.warning("%s: telemetry subscription ended: %s", self._url, e)

    def _publish(self) -> None:
        s = self._state
        if not (math.isfinite(s.lat_deg) and math.isfinite(s.lon_deg) and math.isfinite(s.alt_m)):
            return
        self._latest = Telemetry(
            time_s=self._position_at,
            position=geodetic_to_enu(s.lat_deg, s.lon_deg, s.alt_m, self._settings.origin),
            altitude_rel_m=s.alt_rel_m,
            velocity=s.velocity,
            heading_deg=s.heading_deg,
            armed=s.armed,
            mode=s.mode,
            landed=s.landed,
            battery_remaining=s.battery_remaining,
            battery_voltage_v=s.battery_voltage_v,
            gps_fix=s.gps_fix,
            satellites=s.satellites,
        )
        self._broadcast.publish(self._latest)

    def telemetry(self) -> AsyncIterator[Telemetry]:
        return self._broadcast.stream()

    # ------------------------------------------------------------------ calls
    def _plugins(self, operation: str) -> tuple[mt.TelemetryAsync, ActionAsync, OffboardAsync]:
        tel, action, offboard = self._telemetry, self._action, self._offboard
        if self._closed or tel is None or action is None or offboard is None:
            raise CommandTimeout(f"{operation}: not connected")
        return tel, action, offboard

    async def _call(self, operation: str, call: Awaitable[T], timeout_s: float | None = None) -> T:
        """``call`` within a deadline, MAVSDK errors mapped to ours.

        On timeout the executor call keeps running: it stays tracked (shielded) so that
        close() waits for it before destroying the plugin it is running in.
        """
        timeout_s = self._settings.command_timeout_s if timeout_s is None else timeout_s
        future = asyncio.ensure_future(call)
        self._inflight.add(future)
        future.add_done_callback(self._done)
        started = self._clock()
        try:
            return await asyncio.wait_for(asyncio.shield(future), max(timeout_s, 0.0))
        except TimeoutError:
            raise CommandTimeout(f"{operation}: no answer within {timeout_s:g} s") from None
        except (ActionError, OffboardError, mt.TelemetryError) as e:
            result = e.result.name
            silent = self._clock() - max(self._heard_at, started) > _SILENT_S
            if result in _NO_ANSWER or (result in _AMBIGUOUS and silent):
                raise CommandTimeout(f"{operation}: {result} (vehicle not answering)") from e
            raise CommandDenied(operation, result) from e

    def _done(self, future: asyncio.Future[Any]) -> None:
        self._inflight.discard(future)
        if not future.cancelled():
            future.exception()  # retrieved: a late failure after a timeout is not news

    async def _until(
        self, operation: str, ok: Callable[[], bool], timeout_s: float, what: str
    ) -> None:
        deadline = self._clock() + timeout_s
        while not ok():
            if self._clock() > deadline:
                raise CommandTimeout(f"{operation}: {what} not seen within {timeout_s:g} s")
            await asyncio.sleep(_POLL_S)

    # ------------------------------------------------------------------ operations
    async def wait_ready(self, timeout_s: float) -> None:
        """Wait for global position, home and PX4's arming checks (health)."""
        tel, _, _ = self._plugins("wait_ready")
        deadline = self._clock() + timeout_s
        missing = ["telemetry"]
        while True:
            left = deadline - self._clock()
            with contextlib.suppress(CommandTimeout, CommandDenied):
                h = await self._call("wait_ready: health", tel.health(), min(max(left, 0.1), 2.0))
                checks = (
                    (h.is_global_position_ok, "global position"),
                    (h.is_home_position_ok, "home position"),
                    (h.is_armable, "pre-arm checks (armable)"),
                    (self._latest is not None, "position telemetry"),
                )
                missing = [name for ok, name in checks if not ok]
            if not missing:
                return
            if self._clock() > deadline:
                raise NotReady(f"not ready after {timeout_s:g} s: missing {', '.join(missing)}")
            await asyncio.sleep(0.2)

    async def arm(self) -> None:
        _, action, _ = self._plugins("arm")
        await self._call("arm", action.arm())
        await self._until("arm", lambda: self._state.armed, self._settings.mode_timeout_s, "armed")

    async def disarm(self) -> None:
        _, action, _ = self._plugins("disarm")
        deadline = self._clock() + self._settings.command_timeout_s
        await self._leave_velocity_control("disarm", deadline)
        await self._call("disarm", action.disarm(), deadline - self._clock())
        await self._until(
            "disarm", lambda: not self._state.armed, self._settings.mode_timeout_s, "disarmed"
        )

    async def takeoff(self, altitude_m: float) -> None:
        """Set MIS_TAKEOFF_ALT, take off, return once within altitude_tolerance_m of it."""
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be a positive number, got {altitude_m}")
        _, action, _ = self._plugins("takeoff")
        deadline = self._clock() + self._settings.command_timeout_s
        await self._leave_velocity_control("takeoff", deadline)
        await self._call(
            "takeoff: set altitude",
            action.set_takeoff_altitude(altitude_m),
            deadline - self._clock(),
        )
        await self._call("takeoff", action.takeoff(), deadline - self._clock())
        tol = self._settings.altitude_tolerance_m
        await self._until(
            "takeoff",
            lambda: abs(self._state.alt_rel_m - altitude_m) <= tol,
            self._settings.takeoff_timeout_s,
            f"altitude {altitude_m:g} m +- {tol:g} m",
        )

    async def set_guided(self) -> None:
        """PX4 OFFBOARD: setpoints first (zero until the controller sets one), then start."""
        _, _, offboard = self._plugins("set_guided")
        deadline = self._clock() + self._settings.command_timeout_s
        self._streaming.set()
        try:
            await self._call(
                "set_guided: first setpoint", offboard.set_velocity_ned(self._setpoint())
            )
            self._mavsdk_resending = True
            await self._call(
                "set_guided: offboard start", offboard.start(), deadline - self._clock()
            )
            await self._until(
                "set_guided",
                lambda: self._state.mode is FlightMode.GUIDED,
                self._settings.mode_timeout_s,
                "OFFBOARD mode",
            )
        except BaseException:
            self._guard.reset()
            self._streaming.clear()
            if self._mavsdk_resending:  # MAVSDK repeats the last setpoint: make it zero
                with contextlib.suppress(VehicleError):
                    await self._call("set_guided: zero", asyncio.to_thread(self._send, _ZERO, True))
            raise

    def set_velocity_enu(self, east: float, north: float, up: float) -> None:
        self._guard.set(east, north, up)

    async def hold(self) -> None:
        await self._mode_command("hold", lambda a: a.hold(), {FlightMode.HOLD})

    async def land(self) -> None:
        await self._mode_command("land", lambda a: a.land(), {FlightMode.LAND})

    async def rtl(self) -> None:
        modes = {FlightMode.RTL, FlightMode.LAND}
        await self._mode_command("rtl", lambda a: a.return_to_launch(), modes)

    async def _mode_command(
        self,
        operation: str,
        command: Callable[[ActionAsync], Awaitable[Any]],
        modes: set[FlightMode],
    ) -> None:
        _, action, _ = self._plugins(operation)
        deadline = self._clock() + self._settings.command_timeout_s
        await self._leave_velocity_control(operation, deadline)
        await self._call(operation, command(action), deadline - self._clock())
        await self._until(
            operation,
            # landing may be over (disarmed, back in Hold) before the mode is seen
            lambda: self._state.mode in modes or (operation != "hold" and not self._state.armed),
            self._settings.mode_timeout_s,
            "/".join(sorted(m.name for m in modes)) + " mode",
        )

    async def _leave_velocity_control(self, operation: str, deadline: float) -> None:
        """Stop our stream, zero MAVSDK's repeated setpoint and stop it.

        Offboard.stop() also switches PX4 to Hold, so land/rtl brake first and then go on.
        """
        self._guard.reset()
        self._streaming.clear()
        if not self._mavsdk_resending or self._offboard is None:
            return
        offboard = self._offboard
        await self._call(
            f"{operation}: zero setpoint",
            asyncio.to_thread(self._send, _ZERO, True),
            deadline - self._clock(),
        )
        try:
            await self._call(
                f"{operation}: offboard stop", offboard.stop(), deadline - self._clock()
            )
        except CommandDenied as e:  # the zero is being re-sent: safe; go on with ``operation``
            log.warning("%s: %s", self._url, e)
            return
        self._mavsdk_resending = False

    # ------------------------------------------------------------------ setpoint stream
    def _setpoint(self, velocity: Enu | None = None) -> VelocityNedYaw:
        v = self._guard.current() if velocity is None else velocity
        ned = enu_to_ned(*v)
        yaw = self._state.heading_deg
        return VelocityNedYaw(ned.north, ned.east, ned.down, yaw if math.isfinite(yaw) else 0.0)

    def _send(self, velocity: Enu | None, force: bool = False) -> None:
        """One setpoint (the guard's when ``velocity`` is None), from a thread; raises."""
        with self._send_lock:
            offboard = self._offboard
            if offboard is not None and (force or self._streaming.is_set()):
                offboard._plugin.set_velocity_ned(self._setpoint(velocity))  # sync, thread-safe

    def _stream(self) -> None:
        period = 1.0 / self._settings.setpoint_rate_hz
        due = time.monotonic()
        while not self._stop.wait(max(0.0, due - time.monotonic())):
            due = max(due + period, time.monotonic())  # late (stall): no catch-up burst
            try:
                self._send(None)
            except MavsdkError as e:
                log.debug("%s: setpoint not sent: %s", self._url, e)

    # ------------------------------------------------------------------ teardown
    async def close(self) -> None:
        """Stop the stream (PX4 holds), end subscriptions, destroy plugins, then Mavsdk."""
        if self._closed:
            return
        self._closed = True
        if self._mavsdk_resending and self._connected:
            with contextlib.suppress(VehicleError):
                await self._leave_velocity_control("close", self._clock() + 2.0)
        self._connected = False
        self._guard.reset()
        self._streaming.clear()
        self._stop.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 5.0)
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._inflight:  # MAVSDK's own timeouts end these within a few seconds
            await asyncio.wait(self._inflight, timeout=self._settings.command_timeout_s + 5.0)
        plugins = [p for p in (self._telemetry, self._action, self._offboard) if p is not None]
        self._telemetry = self._action = self._offboard = None
        if self._inflight or (self._thread is not None and self._thread.is_alive()):
            log.error("%s: MAVSDK calls still running; leaking the instance", self._url)
        elif self._mavsdk is not None:
            for plugin in plugins:
                plugin.destroy()
            self._mavsdk.destroy()
        self._mavsdk = self._system = None
        self._broadcast.close()
