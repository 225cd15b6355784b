"""The pymavlink adapter: ArduCopter (GUIDED) and PX4 (OFFBOARD) over any MAVLink transport.

Transport and codec come from pymavlink (``mavutil.mavlink_connection``: UDP, TCP,
serial); reading is event-driven on the asyncio loop (``add_reader`` on the link's file
descriptor), so one process can drive many vehicles without a thread each. MAVLink 2
only: ``MAVLINK20`` is set for the process before pymavlink is imported (pymavlink itself
sets it the moment it hears a MAVLink 2 packet, so this only removes a race).

The agent talks to its vehicle with the vehicle's system id and the onboard computer's
component id (191), distinct from the autopilot's (1).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
from collections import Counter
from collections.abc import AsyncIterator, Callable

from swarmctl.geo import enu_to_ned, geodetic_to_enu, ned_to_enu
from swarmctl.vehicle import modes
from swarmctl.vehicle.link import Broadcast, Clock, SetpointGuard
from swarmctl.vehicle.types import (
    Autopilot,
    CommandDenied,
    CommandTimeout,
    FlightMode,
    LandedState,
    LinkLost,
    LinkSettings,
    NoHeartbeat,
    NotReady,
    Telemetry,
    VehicleError,
)

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # must see MAVLINK20 first

M = mavutil.mavlink
_log = logging.getLogger(__name__)

VELOCITY_ONLY = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
_AUTOPILOTS = {
    M.MAV_AUTOPILOT_ARDUPILOTMEGA: Autopilot.ARDUPILOT,
    M.MAV_AUTOPILOT_PX4: Autopilot.PX4,
}
_LANDED = {
    M.MAV_LANDED_STATE_ON_GROUND: LandedState.ON_GROUND,
    M.MAV_LANDED_STATE_IN_AIR: LandedState.IN_AIR,
    M.MAV_LANDED_STATE_TAKEOFF: LandedState.TAKING_OFF,
    M.MAV_LANDED_STATE_LANDING: LandedState.LANDING,
}
_STREAMS = (  # message, rate in Hz (None: the telemetry rate)
    (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, None),
    (M.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
    (M.MAVLINK_MSG_ID_GPS_RAW_INT, 2.0),
    (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
)
_RETRY_S = 0.5  # COMMAND_LONG resend period while no ACK came back


def _result_name(result: int) -> str:
    entry = M.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry else str(result)


def _command_name(command: int) -> str:
    entry = M.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry else str(command)


class PymavlinkLink:
    def __init__(self, url: str, settings: LinkSettings, clock: Clock) -> None:
        self._device = url.removeprefix("serial:")
        self._settings, self._clock = settings, clock
        self._guard = SetpointGuard(settings, clock)
        self._broadcast = Broadcast()
        self._conn: mavutil.mavfile | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._stream_task: asyncio.Task[None] | None = None
        self._acks: dict[int, asyncio.Future[int]] = {}
        self._command_locks: dict[int, asyncio.Lock] = {}  # ACKs name only the command
        self._in_progress: set[int] = set()  # commands the autopilot said it is working on
        self._watchers: list[tuple[Callable[[], bool], asyncio.Future[None]]] = []
        self._autopilot, self._sysid = Autopilot.OTHER, 0
        self._last_heartbeat_s = -math.inf
        self._msgs: dict[str, object] = {}  # latest message of each type we use
        self._latest: Telemetry | None = None
        self.counters: Counter[str] = Counter()  # bad data, other systems, ...

    # --- identity and state ------------------------------------------------------------
    @property
    def autopilot(self) -> Autopilot:
        return self._autopilot

    @property
    def system_id(self) -> int:
        return self._sysid

    @property
    def latest(self) -> Telemetry | None:
        return self._latest

    @property
    def healthy(self) -> bool:
        return self._clock() - self._last_heartbeat_s <= self._settings.heartbeat_timeout_s

    @property
    def mode(self) -> FlightMode:
        hb = self._msgs.get("HEARTBEAT")
        return modes.decode(self._autopilot, hb.custom_mode) if hb else FlightMode.UNKNOWN

    @property
    def armed(self) -> bool:
        hb = self._msgs.get("HEARTBEAT")
        return bool(hb and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def streaming(self) -> bool:
        return self._stream_task is not None

    # --- connection ----------------------------------------------------------------------
    async def connect(self, timeout_s: float) -> None:
        """Open the transport and wait for the autopilot; on failure nothing stays open."""
        self._loop = asyncio.get_running_loop()
        deadline = self._clock() + timeout_s
        try:
            self._conn = await asyncio.wait_for(
                asyncio.to_thread(
                    mavutil.mavlink_connection,
                    self._device,
                    source_system=255,
                    source_component=M.MAV_COMP_ID_ONBOARD_COMPUTER,
                ),
                timeout_s,
            )
        except (OSError, TimeoutError, ValueError) as err:
            raise VehicleError(f"cannot open {self._device}: {err}") from None
        self._loop.add_reader(self._conn.fd, self._on_readable)
        self._tasks.append(asyncio.create_task(self._heartbeats()))
        try:
            remaining = max(0.0, deadline - self._clock())
            try:
                await self._until(lambda: self._sysid != 0, remaining, "heartbeat")
            except CommandTimeout:
                raise NoHeartbeat(
                    f"{self._device}: no autopilot heartbeat within {timeout_s:g} s"
                ) from None
            if self._autopilot is Autopilot.OTHER:
                raise VehicleError(f"{self._device}: autopilot is neither ArduPilot nor PX4")
        except VehicleError:
            await self.close()
            raise
        self._conn.mav.srcSystem = self._sysid  # the vehicle's id, the companion's component
        await self._request_streams()

    async def _request_streams(self) -> None:
        """Ask for the rates we need; an autopilot that refuses keeps its defaults."""
        for msg_id, hz in _STREAMS:
            interval_us = 1e6 / (hz or self._settings.telemetry_rate_hz)
            with contextlib.suppress(CommandDenied, CommandTimeout):
                await self._command(
                    M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, timeout=1.5
                )
        await self._request_home()

    async def _request_home(self) -> None:
        with contextlib.suppress(CommandDenied, CommandTimeout):
            await self._command(
                M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, timeout=1.5
            )

    async def wait_ready(self, timeout_s: float) -> None:
        deadline = self._clock() + timeout_s
        next_home_request = self._clock() + 2.0
        while True:
            missing = self._not_ready()
            if not missing:
                return
            if self._clock() > deadline:
                raise NotReady(f"not ready after {timeout_s:g} s: {', '.join(missing)}")
            if "home position" in missing and self._clock() > next_home_request:
                next_home_request = self._clock() + 2.0
                self._tasks.append(asyncio.create_task(self._request_home()))
            await asyncio.sleep(0.1)

    def _not_ready(self) -> list[str]:
        missing = [] if self.healthy else ["heartbeat"]
        gps = self._msgs.get("GPS_RAW_INT")
        if gps is None or gps.fix_type < M.GPS_FIX_TYPE_3D_FIX:
            missing.append("3D GPS fix")
        if "HOME_POSITION" not in self._msgs:
            missing.append("home position")
        status = self._msgs.get("SYS_STATUS")
        prearm = M.MAV_SYS_STATUS_PREARM_CHECK
        if status is None:
            missing.append("system status")
        elif status.onboard_control_sensors_present & prearm and not (
            status.onboard_control_sensors_health & prearm
        ):
            missing.append("pre-arm checks")
        return missing

    async def close(self) -> None:
        await self._stop_stream()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()
        if self._conn is not None:
            if self._loop is not None:
                self._loop.remove_reader(self._conn.fd)
            self._conn.close()
            self._conn = None
        for _, fut in self._watchers:
            if not fut.done():
                fut.cancel()
        self._broadcast.close()

    # --- flying ------------------------------------------------------------------------
    async def set_guided(self) -> None:
        self._guard.reset()
        self._start_stream()  # PX4 accepts OFFBOARD only while setpoints arrive
        if self._autopilot is Autopilot.PX4 and self.mode is not FlightMode.GUIDED:
            await asyncio.sleep(3.0 / self._settings.setpoint_rate_hz)
        await self._set_mode(FlightMode.GUIDED)

    async def arm(self) -> None:
        """Arm; an ArduCopter is put in GUIDED first (companion computers arm there, and
        its GUIDED takeoff needs it)."""
        if self._autopilot is Autopilot.ARDUPILOT and self.mode is not FlightMode.GUIDED:
            await self._set_mode(FlightMode.GUIDED)
        await self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        await self._until(lambda: self.armed, self._settings.mode_timeout_s, "armed")

    async def disarm(self) -> None:
        await self._stop_stream()
        await self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        await self._until(lambda: not self.armed, self._settings.mode_timeout_s, "disarmed")

    async def takeoff(self, altitude_m: float) -> None:
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be a positive number, got {altitude_m}")
        await self._stop_stream()
        nan = math.nan
        if self._autopilot is Autopilot.ARDUPILOT:  # GUIDED takeoff, altitude above home
            if self.mode is not FlightMode.GUIDED:
                await self._set_mode(FlightMode.GUIDED)
            await self._command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, 0, 0, altitude_m)
        else:  # PX4 takes param7 as AMSL; NaN elsewhere means "current"
            home = self._msgs.get("HOME_POSITION")
            if home is None:
                raise NotReady("takeoff: home position unknown")
            amsl = home.altitude / 1000.0 + altitude_m
            await self._command(M.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, amsl)
        target = altitude_m - self._settings.altitude_tolerance_m
        await self._until(
            lambda: self._latest is not None and self._latest.altitude_rel_m >= target,
            self._settings.takeoff_timeout_s,
            f"climb to {altitude_m:g} m",
        )

    def set_velocity_enu(self, east: float, north: float, up: float) -> None:
        self._guard.set(east, north, up)

    async def hold(self) -> None:
        await self._stop_stream()
        await self._set_mode(FlightMode.HOLD)

    async def land(self) -> None:
        await self._stop_stream()
        await self._set_mode(FlightMode.LAND)

    async def rtl(self) -> None:
        await self._stop_stream()
        await self._set_mode(FlightMode.RTL)

    def telemetry(self) -> AsyncIterator[Telemetry]:
        return self._broadcast.stream()

    # --- commands ----------------------------------------------------------------------
    async def _command(self, command: int, *params: float, timeout: float | None = None) -> None:
        """COMMAND_LONG until a final COMMAND_ACK; retried every 0.5 s; typed errors.

        One at a time per command id, since a COMMAND_ACK names only the command.
        """
        lock = self._command_locks.setdefault(command, asyncio.Lock())
        async with lock:
            await self._command_once(command, params, timeout)

    async def _command_once(
        self, command: int, params: tuple[float, ...], timeout: float | None
    ) -> None:
        name = _command_name(command)
        if self._conn is None:
            raise VehicleError(f"{name}: link not connected")
        if not self.healthy:
            raise LinkLost(f"{name}: no heartbeat for {self._settings.heartbeat_timeout_s:g} s")
        timeout = timeout or self._settings.command_timeout_s
        p = [*params, *([0.0] * (7 - len(params)))]
        fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        self._acks[command] = fut
        deadline = self._clock() + timeout
        try:
            for confirmation in range(256):
                if fut.done() or self._clock() >= deadline:
                    break
                if command not in self._in_progress:
                    self._conn.mav.command_long_send(self._sysid, 1, command, confirmation, *p)
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(
                        asyncio.shield(fut), min(_RETRY_S, deadline - self._clock())
                    )
        finally:
            self._acks.pop(command, None)
            self._in_progress.discard(command)
        if not fut.done():
            fut.cancel()
            raise CommandTimeout(f"{name}: no answer within {timeout:g} s")
        if fut.result() != M.MAV_RESULT_ACCEPTED:
            raise CommandDenied(name, _result_name(fut.result()))

    async def _set_mode(self, mode: FlightMode) -> None:
        custom = modes.REQUEST[self._autopilot][mode]
        await self._command(M.MAV_CMD_DO_SET_MODE, *modes.set_mode_params(self._autopilot, custom))
        await self._until(lambda: self.mode is mode, self._settings.mode_timeout_s, f"mode {mode}")

    async def _until(self, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait until ``condition`` holds, re-checked on every message (CommandTimeout)."""
        if condition():
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        entry = (condition, fut)
        self._watchers.append(entry)
        try:
            await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise CommandTimeout(f"{what}: not reached within {timeout_s:g} s") from None
        finally:
            with contextlib.suppress(ValueError):
                self._watchers.remove(entry)

    # --- streaming and heartbeats ----------------------------------------------------------
    def _start_stream(self) -> None:
        if self._stream_task is None:
            self._stream_task = asyncio.create_task(self._stream())

    async def _stop_stream(self) -> None:
        task, self._stream_task = self._stream_task, None
        if task is not None:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        self._guard.reset()

    async def _stream(self) -> None:
        """The velocity setpoint at setpoint_rate_hz, NED at the wire (velocity-only)."""
        period = 1.0 / self._settings.setpoint_rate_hz
        loop = asyncio.get_running_loop()
        next_at = loop.time()
        while self._conn is not None:
            north, east, down = enu_to_ned(*self._guard.current())
            self._conn.mav.set_position_target_local_ned_send(
                0,
                self._sysid,
                1,
                M.MAV_FRAME_LOCAL_NED,
                VELOCITY_ONLY,
                0,
                0,
                0,
                north,
                east,
                down,
                0,
                0,
                0,
                0,
                0,
            )
            next_at = max(next_at + period, loop.time())
            await asyncio.sleep(next_at - loop.time())

    async def _heartbeats(self) -> None:
        while self._conn is not None:
            self._conn.mav.heartbeat_send(
                M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE
            )
            await asyncio.sleep(1.0)

    # --- receiving -----------------------------------------------------------------------
    def _on_readable(self) -> None:
        while self._conn is not None:
            try:
                msg = self._conn.recv_msg()
            except Exception:  # a transport or codec fault must not stop the loop
                self.counters["receive_errors"] += 1
                _log.debug("receive error on %s", self._device, exc_info=True)
                return
            if msg is None:
                return
            self._dispatch(msg)

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters["bad_data"] += 1
            return
        if self._sysid and msg.get_srcSystem() != self._sysid:
            self.counters["other_systems"] += 1
            return
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != 1 or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                return  # a GCS, camera or another companion on the link
            if not self._sysid:
                self._sysid = msg.get_srcSystem()
                self._autopilot = _AUTOPILOTS.get(msg.autopilot, Autopilot.OTHER)
            self._last_heartbeat_s = self._clock()
            self._msgs[kind] = msg
            if self._stream_task is not None and self.mode is not FlightMode.GUIDED:
                self._guard.reset()  # someone else took over: do not resume a stale command
        elif kind == "COMMAND_ACK":
            fut = self._acks.get(msg.command)
            if fut is not None and not fut.done():
                if msg.result == M.MAV_RESULT_IN_PROGRESS:
                    self._in_progress.add(msg.command)
                else:
                    fut.set_result(msg.result)
        elif kind in ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE", "HOME_POSITION"):
            self._msgs[kind] = msg
        elif kind == "GLOBAL_POSITION_INT":
            self._msgs[kind] = msg
            self._publish(msg)
        self._wake_watchers()

    def _wake_watchers(self) -> None:
        for condition, fut in list(self._watchers):
            if not fut.done() and condition():
                fut.set_result(None)

    def _publish(self, gpi) -> None:
        status, gps, ext = (
            self._msgs.get(k) for k in ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE")
        )
        battery = status.battery_remaining if status else -1
        voltage = status.voltage_battery if status else 0xFFFF
        self._latest = Telemetry(
            time_s=self._clock(),
            position=geodetic_to_enu(
                gpi.lat / 1e7, gpi.lon / 1e7, gpi.alt / 1000.0, self._settings.origin
            ),
            altitude_rel_m=gpi.relative_alt / 1000.0,
            velocity=ned_to_enu(gpi.vx / 100.0, gpi.vy / 100.0, gpi.vz / 100.0),
            heading_deg=gpi.hdg / 100.0 if gpi.hdg != 0xFFFF else math.nan,
            armed=self.armed,
            mode=self.mode,
            landed=_LANDED.get(ext.landed_state, LandedState.UNKNOWN)
            if ext
            else LandedState.UNKNOWN,
            battery_remaining=battery / 100.0 if battery >= 0 else math.nan,
            battery_voltage_v=voltage / 1000.0 if voltage != 0xFFFF else math.nan,
            gps_fix=gps.fix_type if gps else 0,
            satellites=gps.satellites_visible if gps else 0,
        )
        self._broadcast.publish(self._latest)
