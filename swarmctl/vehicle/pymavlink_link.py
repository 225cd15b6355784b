"""The pymavlink adapter: ArduCopter (GUIDED) and PX4 (OFFBOARD) over any MAVLink transport.

Transport and codec come from pymavlink (``mavutil.mavlink_connection``: UDP, TCP,
serial); reading is event-driven on the asyncio loop (``add_reader`` on the link's file
descriptor), so one process can drive many vehicles without a thread each. MAVLink 2
only: importing this module sets ``MAVLINK20`` for the whole process before pymavlink is
imported (pymavlink itself sets it the moment it hears a MAVLink 2 packet, so this only
removes a race; a process-wide side effect, on purpose and only here). For the same
reason, unless the environment names one, the dialect is ``ardupilotmega`` (it has every
message either autopilot sends that this adapter reads) rather than pymavlink's default
``all``, which costs an agent 60 ms and 7 MiB more at start; messages only ``all`` knows
arrive as ``UNKNOWN_<id>`` and are ignored, as they were. Every link opens its connection
with that dialect named, because mavutil keeps one dialect for the whole process and
anything else in it may switch it (a ``mavlink_connection(dialect="common")`` made
ArduCopter's EKF_STATUS_REPORT unknown to every link opened after it).

The agent talks as the vehicle's system id with the onboard computer's component id
(191), distinct from the autopilot's (1). Leaving velocity control always streams zero
velocity until the new mode is confirmed, so no autopilot coasts on a stale setpoint;
when someone else (pilot, failsafe) takes the vehicle out of GUIDED/OFFBOARD the stream
stops at once and stays off until ``set_guided()`` is called again.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import os
from collections import Counter
from collections.abc import AsyncIterator, Coroutine
from typing import Any

from swarmctl.geo import Enu, enu_to_ned
from swarmctl.vehicle.autopilots import KNOWN, for_heartbeat
from swarmctl.vehicle.autopilots.base import Profile
from swarmctl.vehicle.failsafe import check_failsafe
from swarmctl.vehicle.link import (
    MODE_RETRY_S,
    Broadcast,
    Clock,
    SetpointGuard,
    StatusTexts,
    arm_explained,
)
from swarmctl.vehicle.mavlink_commands import CommandSender, Waiters
from swarmctl.vehicle.mavlink_params import ParamClient
from swarmctl.vehicle.mavlink_telemetry import KEPT as _KEPT
from swarmctl.vehicle.mavlink_telemetry import telemetry_from
from swarmctl.vehicle.settings import LinkSettings
from swarmctl.vehicle.types import (
    Autopilot,
    CommandDenied,
    CommandTimeout,
    FailsafeCheck,
    FlightMode,
    LinkLost,
    LossHold,
    NoHeartbeat,
    NotReady,
    Telemetry,
    VehicleError,
)

os.environ["MAVLINK20"] = "1"
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")  # not "all": see the docstring
from pymavlink import mavutil  # must see MAVLINK20 and MAVLINK_DIALECT first

DIALECT = os.environ["MAVLINK_DIALECT"]  # every link's (mavutil may be switched meanwhile)
M = mavutil.mavlink
_LAT_MAX, _LON_MAX = 90 * 10**7, 180 * 10**7  # GLOBAL_POSITION_INT's degE7
_log = logging.getLogger(__name__)
COMPONENT = M.MAV_COMP_ID_ONBOARD_COMPUTER  # 191

VELOCITY_ONLY = (  # ignore position, acceleration, yaw and yaw rate: 0b0000_1101_1100_0111
    M.POSITION_TARGET_TYPEMASK_X_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
VELOCITY_ACCEL = VELOCITY_ONLY & ~(  # the same, with the acceleration as feed-forward
    M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
_STREAMS = (  # message, rate in Hz (None: the telemetry rate)
    (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, None),
    (M.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
    (M.MAVLINK_MSG_ID_GPS_RAW_INT, 2.0),
    (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
)
_UNUSED_STREAMS = (  # not needed without a camera detector: link.stop_unused_streams
    M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_VFR_HUD,
)
_DEAD_WAKEUPS = 50  # readable with nothing to read this many times in a row: EOF
_FAILSAFE_STATES = (M.MAV_STATE_CRITICAL, M.MAV_STATE_EMERGENCY)
_RC = M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER


class PymavlinkLink:
    def __init__(self, url: str, settings: LinkSettings, clock: Clock) -> None:
        self._device = url.removeprefix("serial:")
        self._settings, self._clock = settings, clock
        self._guard = SetpointGuard(settings, clock)
        self._broadcast = Broadcast()
        self._conn: mavutil.mavfile | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._stream_task: asyncio.Task[None] | None = None
        self._own_mode_change = False  # we are changing the mode: not GUIDED is expected
        self._commands = CommandSender(self._send_command, clock)
        self._waiters = Waiters()
        self._operation = asyncio.Lock()  # one flight operation at a time
        self._profile: Profile | None = None  # the autopilot's, from its first heartbeat
        self._sysid = settings.vehicle_sysid or 0
        self._known = False  # heard our autopilot at least once
        self._last_heartbeat_s = -math.inf
        self._msgs: dict[str, Any] = {}  # latest message of each type we use
        self._latest: Telemetry | None = None
        self._empty_wakeups = 0
        self._texts = StatusTexts(clock)
        self._silence_s = 0.0  # the stream's silence when the vehicle last left it
        self._params = ParamClient(self._send_param_read, self._send_param_set,
                                   bytewise=lambda: self.profile.bytewise_params)  # fmt: skip
        self.counters: Counter[str] = Counter()

    # --- identity and state ------------------------------------------------------------
    @property
    def autopilot(self) -> Autopilot:
        return self._profile.autopilot if self._profile is not None else Autopilot.OTHER

    @property
    def profile(self) -> Profile:
        """The autopilot's profile (known once connected)."""
        if self._profile is None:
            raise VehicleError(f"{self._device}: no autopilot heard yet")
        return self._profile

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
    def streaming(self) -> bool:
        return self._stream_task is not None

    @property
    def loss_hold(self) -> LossHold | None:
        return self._profile.loss_hold(self._settings) if self._profile is not None else None

    @property
    def silence_s(self) -> float:
        return self._silence_s

    @property
    def notice(self) -> str:
        return self._texts.notice

    @property
    def mode(self) -> FlightMode:
        hb = self._msgs.get("HEARTBEAT")
        if hb is None or self._profile is None:
            return FlightMode.UNKNOWN
        return self._profile.decode_mode(hb.custom_mode)

    @property
    def armed(self) -> bool:
        hb = self._msgs.get("HEARTBEAT")
        return bool(hb and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def airborne(self) -> bool:
        ext, gpi = self._msgs.get("EXTENDED_SYS_STATE"), self._msgs.get("GLOBAL_POSITION_INT")
        if ext is not None and ext.landed_state != M.MAV_LANDED_STATE_UNDEFINED:
            return ext.landed_state != M.MAV_LANDED_STATE_ON_GROUND
        return bool(gpi and gpi.relative_alt > 1000)  # no landed state: above 1 m

    # --- connection ----------------------------------------------------------------------
    async def connect(self, timeout_s: float) -> None:
        """Open the transport and wait for the autopilot; on failure nothing stays open."""
        if self._conn is not None:
            raise VehicleError(f"{self._device}: already connected")
        self._loop = asyncio.get_running_loop()
        deadline = self._clock() + timeout_s
        self._conn = await self._open(timeout_s)
        self._loop.add_reader(self._conn.fd, self._on_readable)
        self._spawn(self._heartbeats())
        try:
            remaining = max(0.0, deadline - self._clock())
            try:
                await self._waiters.until(lambda: self._known, remaining, "heartbeat")
            except CommandTimeout:
                raise NoHeartbeat(
                    f"{self._device}: no autopilot heartbeat within {timeout_s:g} s"
                ) from None
            if self._profile is None:
                raise VehicleError(f"{self._device}: autopilot is none of {KNOWN}")
        except VehicleError:
            await self.close()
            raise
        self._spawn(self._request_streams())  # in the background: connect is done

    async def _open(self, timeout_s: float) -> mavutil.mavfile:
        """mavlink_connection in a thread (TCP and serial opens block); one that opens
        after we gave up is closed, not leaked."""
        loop = asyncio.get_running_loop()
        opening = loop.run_in_executor(
            None,
            lambda: mavutil.mavlink_connection(
                self._device, source_system=self._sysid, source_component=COMPONENT,
                dialect=DIALECT,
            ),
        )
        try:
            return await asyncio.wait_for(asyncio.shield(opening), timeout_s)
        except (OSError, TimeoutError, ValueError) as err:
            opening.add_done_callback(
                lambda f: f.result().close() if not f.cancelled() and not f.exception() else None
            )
            raise VehicleError(f"cannot open {self._device}: {err or 'timed out'}") from None

    def _spawn(self, coro: Coroutine[Any, Any, Any]) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _request_streams(self) -> None:
        """Ask for the rates we need; an autopilot that refuses keeps its defaults."""
        extra = self.profile.extra_streams
        stop = _UNUSED_STREAMS if self._settings.stop_unused_streams else ()
        for msg_id, hz in (*_STREAMS, *extra, *((m, -1.0) for m in stop)):
            interval_us = -1.0 if hz == -1.0 else 1e6 / (hz or self._settings.telemetry_rate_hz)
            with contextlib.suppress(CommandDenied, CommandTimeout):
                await self._command(
                    M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, timeout=1.5
                )
        await self._request_home()

    async def _request_home(self) -> None:
        with contextlib.suppress(CommandDenied, CommandTimeout):
            home = M.MAVLINK_MSG_ID_HOME_POSITION
            await self._command(M.MAV_CMD_REQUEST_MESSAGE, home, timeout=1.5)

    async def wait_ready(self, timeout_s: float) -> None:
        """Until the vehicle could arm in GUIDED/OFFBOARD (see ``_not_ready``). A PX4 that
        landed is back in OFFBOARD with no setpoints, where it cannot arm: it is put in
        Hold first, so that its pre-arm checks are those of a mode it can arm in."""
        deadline = self._clock() + timeout_s
        next_home_request = next_hold = self._clock() + 2.0
        while True:
            missing = self._not_ready()
            if not missing:
                return
            if self._clock() > deadline:
                raise NotReady(f"not ready after {timeout_s:g} s: {', '.join(missing)}")
            if "home position" in missing and self._clock() > next_home_request:
                next_home_request = self._clock() + 2.0
                self._spawn(self._request_home())
            if self._stranded_in_offboard() and self._clock() > next_hold:
                next_hold = self._clock() + 2.0
                self._spawn(self._leave_stale_offboard())
            await self._until_ready(0.1)

    async def _until_ready(self, timeout_s: float) -> None:
        """Wait at most ``timeout_s``, less if a message makes the vehicle ready: a start
        ends when the last missing message arrives, not at the next tick of a poll."""
        try:
            await self._waiters.until(lambda: not self._not_ready(), timeout_s, "ready")
        except CommandTimeout:
            return
        except LinkLost:  # closed or lost: wait as a poll does, wait_ready's checks say why
            await asyncio.sleep(timeout_s)

    def _not_ready(self) -> list[str]:
        """What keeps the vehicle from arming in the mode the agent flies. ArduCopter's
        SYS_STATUS pre-arm bit is computed for the *current* mode (STABILIZE after boot
        needs no position), and its GPS fix and home come ~20 s before the EKF uses GPS:
        the position estimate is read from EKF_STATUS_REPORT."""
        missing = [] if self.healthy else ["heartbeat"]
        if "HEARTBEAT" not in self._msgs:
            missing.append("flight mode")
        gps = self._msgs.get("GPS_RAW_INT")
        if gps is None or gps.fix_type < M.GPS_FIX_TYPE_3D_FIX:
            missing.append("3D GPS fix")
        if "HOME_POSITION" not in self._msgs:
            missing.append("home position")
        if not self.position_estimate:
            ekf = self._msgs.get("EKF_STATUS_REPORT")
            seen = f"flags {ekf.flags:#06x}" if ekf else "no EKF_STATUS_REPORT heard"
            missing.append(f"position estimate (EKF not using GPS yet: {seen})")
        if self._stranded_in_offboard():
            missing.append("a mode to arm in (OFFBOARD without setpoints after a landing)")
        status = self._msgs.get("SYS_STATUS")
        prearm = M.MAV_SYS_STATUS_PREARM_CHECK
        if status is None:
            missing.append("system status")
        elif status.onboard_control_sensors_present & prearm and not (
            status.onboard_control_sensors_health & prearm
        ) and not self.armed:  # armed (flying in a mode it cannot arm in): nothing to check
            missing.append("pre-arm checks")
        return missing

    @property
    def position_estimate(self) -> bool:
        """The autopilot's estimator has the position arming needs (its profile says
        which: ArduCopter's EKF_STATUS_REPORT flags)."""
        ekf = self._msgs.get("EKF_STATUS_REPORT")
        return self._profile is None or self._profile.position_estimate(ekf and ekf.flags)

    def _stranded_in_offboard(self) -> bool:
        """Disarmed where it cannot arm (PX4 after a landing: back in OFFBOARD)."""
        streaming = self._stream_task is not None
        return self._profile is not None and self._profile.stranded(
            self.armed, self.mode, streaming
        )

    async def _leave_stale_offboard(self) -> None:
        with contextlib.suppress(VehicleError):
            async with self._operation:
                if self._stranded_in_offboard():
                    _log.info("%s: disarmed in OFFBOARD after landing: Hold", self._device)
                    await self._set_mode(FlightMode.HOLD)

    async def ensure_failsafe(self, apply: bool) -> list[FailsafeCheck]:
        wanted = self.profile.failsafe_params(self._settings)
        return await check_failsafe(self._params, wanted, apply, self._settings.mode_timeout_s)

    async def close(self) -> None:
        if self._stream_task is not None and self._conn is not None and self.healthy:
            self._guard.reset()  # a few zero setpoints first: stop, do not coast
            await asyncio.sleep(3.0 / self._settings.setpoint_rate_hz)
        self._cancel_stream()
        self._commands.close()
        self._waiters.close()
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._conn is not None:
            if self._settings.stop_unused_streams and self._known:
                self._restore_streams()
            if self._loop is not None:
                self._loop.remove_reader(self._conn.fd)
            self._conn.close()
            self._conn = None
        self._broadcast.close()

    # --- flying ------------------------------------------------------------------------
    async def set_guided(self) -> None:
        async with self._operation:
            self._guard.reset()
            started = self._stream_task is None
            self._own_mode_change = True
            self._start_stream()  # PX4 accepts OFFBOARD only while setpoints arrive
            try:
                lead = self.profile.stream_before_guided_s  # PX4 takes it once they arrive
                if lead > 0 and self.mode is not FlightMode.GUIDED:
                    await asyncio.sleep(lead)
                await self._set_mode(FlightMode.GUIDED, retry_rejected=True)
            except BaseException:
                if started:
                    self._cancel_stream()
                raise
            finally:
                self._own_mode_change = False

    async def arm(self) -> None:
        """Arm, in the mode the profile arms in (ArduCopter: GUIDED, where companion
        computers arm and its GUIDED takeoff needs it), a stranded PX4 put in Hold first. A
        refusal says why when the autopilot did (its STATUSTEXT, e.g. "Arm: Need Position
        Estimate")."""
        async with self._operation:
            wanted = self.profile.arm_mode
            if wanted is not None and self.mode is not wanted:
                await self._set_mode(wanted)
            if self._stranded_in_offboard():
                await self._set_mode(FlightMode.HOLD)
            await arm_explained(
                lambda: self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), self._texts, self._clock
            )
            await self._until(lambda: self.armed, self._settings.mode_timeout_s, "armed")

    async def disarm(self) -> None:
        async with self._operation:
            self._guard.reset()  # zeros while we ask; the stream stops only if it worked
            await self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
            await self._until(lambda: not self.armed, self._settings.mode_timeout_s, "disarmed")
            self._cancel_stream()

    async def takeoff(self, altitude_m: float) -> None:
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be a positive number, got {altitude_m}")
        async with self._operation:
            if self.airborne:
                raise CommandDenied("NAV_TAKEOFF", "DENIED", "already in the air")
            self._cancel_stream()  # a velocity setpoint would abort a GUIDED takeoff
            gpi = self._msgs.get("GLOBAL_POSITION_INT")
            params = self.profile.takeoff_params(altitude_m, gpi.alt / 1000.0 if gpi else None)
            wanted = self.profile.arm_mode  # ArduCopter: a GUIDED takeoff
            if wanted is not None and self.mode is not wanted:
                await self._set_mode(wanted)
            await self._command(M.MAV_CMD_NAV_TAKEOFF, *params)
            target = altitude_m - self._settings.altitude_tolerance_m
            await self._until(
                lambda: self._latest is not None and self._latest.altitude_rel_m >= target,
                self._settings.takeoff_timeout_s,
                f"climb to {altitude_m:g} m",
            )

    def set_velocity_enu(
        self, east: float, north: float, up: float, accel: Enu | None = None
    ) -> None:
        self._guard.set(east, north, up, accel)

    async def hold(self) -> None:
        await self._leave_velocity_control(FlightMode.HOLD)

    async def land(self) -> None:
        await self._leave_velocity_control(FlightMode.LAND)

    async def rtl(self) -> None:
        await self._leave_velocity_control(FlightMode.RTL)

    async def _leave_velocity_control(self, mode: FlightMode) -> None:
        """Zero velocity until the autopilot shows ``mode``, then stop streaming. If the
        change is refused the vehicle stays in GUIDED/OFFBOARD, stopped, still streaming."""
        async with self._operation:
            self._guard.reset()
            self._own_mode_change = True
            try:
                await self._set_mode(mode)
            finally:
                self._own_mode_change = False
            self._cancel_stream()

    def telemetry(self) -> AsyncIterator[Telemetry]:
        return self._broadcast.stream()

    # --- commands ----------------------------------------------------------------------
    def _restore_streams(self) -> None:
        """The stopped streams back at the autopilot's default rates (interval 0), so a
        ground station that joins this link later finds them (best effort: no Ack awaited)."""
        for msg_id in _UNUSED_STREAMS:
            with contextlib.suppress(Exception):  # the link may be gone already
                self._send_command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, (msg_id, 0, 0, 0, 0, 0, 0))

    def _send_command(self, command: int, confirmation: int, params: tuple[float, ...]) -> None:
        if self._conn is None:
            raise LinkLost("link closed")
        self._conn.mav.command_long_send(self._sysid, 1, command, confirmation, *params)

    def _send_param_read(self, name: bytes) -> None:
        if self._conn is None:
            raise LinkLost("link closed")
        self._conn.mav.param_request_read_send(self._sysid, 1, name, -1)

    def _send_param_set(self, name: bytes, wire: float, ptype: int) -> None:
        if self._conn is None:
            raise LinkLost("link closed")
        self._conn.mav.param_set_send(self._sysid, 1, name, wire, ptype)

    async def _command(self, command: int, *params: float, timeout: float | None = None) -> None:
        if self._conn is None:
            raise LinkLost("link not connected")
        if not self.healthy:
            timeout_s = self._settings.heartbeat_timeout_s
            raise LinkLost(f"no heartbeat for {timeout_s:g} s: command not sent")
        await self._commands.run(command, params, timeout or self._settings.command_timeout_s)

    async def _set_mode(self, mode: FlightMode, retry_rejected: bool = False) -> None:
        """DO_SET_MODE until the heartbeat shows ``mode``: a "not yet" (PX4 while the
        offboard signal builds) with ``retry_rejected``, and an accepted change that does
        not show within MODE_RETRY_S (seen on real PX4), are asked for again."""
        params = self.profile.set_mode_params(self.profile.request(mode))
        deadline = self._clock() + self._settings.mode_timeout_s
        while True:
            try:
                await self._command(M.MAV_CMD_DO_SET_MODE, *params)
            except CommandDenied as refused:
                if not (retry_rejected and refused.result == "TEMPORARILY_REJECTED"):
                    raise
                if self._clock() > deadline:
                    raise
                await asyncio.sleep(0.2)
                continue
            wait = min(MODE_RETRY_S, max(0.0, deadline - self._clock()))
            try:
                await self._until(lambda: self.mode is mode, wait, f"mode {mode}")
                return
            except CommandTimeout:
                if self._clock() >= deadline:
                    raise CommandTimeout(
                        f"mode {mode}: not reached within {self._settings.mode_timeout_s:g} s"
                    ) from None
                _log.warning("%s: mode %s accepted but not shown: asking again", self._device, mode)

    async def _until(self, condition, timeout_s: float, what: str) -> None:
        await self._waiters.until(condition, timeout_s, what)

    # --- streaming and heartbeats ----------------------------------------------------------
    def _start_stream(self) -> None:
        if self._stream_task is None:
            self._stream_task = asyncio.get_running_loop().create_task(self._stream())

    def _cancel_stream(self) -> None:
        task, self._stream_task = self._stream_task, None
        if task is not None:
            task.cancel()
        self._guard.reset()

    async def _stream(self) -> None:
        """The setpoint at setpoint_rate_hz, NED at the wire: velocity, and the
        acceleration feed-forward when the controller gave one."""
        period = 1.0 / self._settings.setpoint_rate_hz
        loop = asyncio.get_running_loop()
        next_at = loop.time()
        while self._conn is not None:
            velocity, accel = self._guard.current()
            north, east, down = enu_to_ned(*velocity)
            mask, acc = VELOCITY_ONLY, (0.0, 0.0, 0.0)
            if accel is not None:
                mask, acc = VELOCITY_ACCEL, tuple(enu_to_ned(*accel))
            self._conn.mav.set_position_target_local_ned_send(
                0, self._sysid, 1, M.MAV_FRAME_LOCAL_NED, mask,
                0, 0, 0, north, east, down, *acc, 0, 0,
            )  # fmt: skip
            self._guard.sent()
            next_at = max(next_at + period, loop.time())
            await asyncio.sleep(next_at - loop.time())

    async def _heartbeats(self) -> None:
        """1 Hz; from system id 0 until our vehicle is known, so that no autopilot takes
        us for its ground station (ArduPilot watches SYSID_MYGCS, 255 by default)."""
        while self._conn is not None:
            self._conn.mav.srcSystem = self._sysid
            self._conn.mav.heartbeat_send(
                M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE
            )
            await asyncio.sleep(1.0)

    # --- receiving -----------------------------------------------------------------------
    def _on_readable(self) -> None:
        got = False
        while self._conn is not None:
            try:
                msg = self._conn.recv_msg()
            except Exception:  # a transport or codec fault must not stop the loop
                self.counters["receive_errors"] += 1
                _log.debug("receive error on %s", self._device, exc_info=True)
                break
            if msg is None:
                break
            got = True
            try:
                self._dispatch(msg)
            except Exception:  # one odd message must not drop the rest of the batch
                self.counters["dispatch_errors"] += 1
                _log.exception("message %s from %s", msg.get_type(), self._device)
        self._empty_wakeups = 0 if got else self._empty_wakeups + 1
        if self._empty_wakeups >= _DEAD_WAKEUPS and self._conn is not None:  # EOF: stop polling
            _log.error("%s: transport closed by the other end", self._device)
            if self._loop is not None:
                self._loop.remove_reader(self._conn.fd)
            self._last_heartbeat_s = -math.inf
            self._waiters.fail(LinkLost(f"{self._device}: transport closed"))

    def _dispatch(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters["bad_data"] += 1
            return
        ours = msg.get_srcComponent() == 1 and (
            not self._known or msg.get_srcSystem() == self._sysid
        )
        if not ours or (not self._known and kind != "HEARTBEAT"):
            self.counters["other_sources"] += 1
            return
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg)
        elif kind == "COMMAND_ACK":
            self._commands.on_ack(msg, self._sysid, COMPONENT)
        elif kind == "PARAM_VALUE":
            self._params.on_value(msg)
        elif kind == "STATUSTEXT":
            warning = msg.severity <= M.MAV_SEVERITY_WARNING
            self._texts.add(str(msg.text), warning)
            level = logging.WARNING if warning else logging.DEBUG
            _log.log(level, "%s says: %s", self._device, msg.text)
        elif kind in _KEPT:
            self._msgs[kind] = msg
        elif kind == "GLOBAL_POSITION_INT":
            if not (-_LAT_MAX <= msg.lat <= _LAT_MAX and -_LON_MAX <= msg.lon <= _LON_MAX):
                self.counters["bad_position"] += 1  # corrupt (or INT32_MAX, "unknown"): a
                return  # finite position thousands of km off would be flown back from
            self._msgs[kind] = msg
            if msg.lat != 0 or msg.lon != 0:  # (0, 0): no position yet, not a place
                self._publish(msg)
        self._waiters.check()

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.autopilot == M.MAV_AUTOPILOT_INVALID:
            return  # a GCS, camera or another companion on the link
        if not self._known:
            if self._sysid and msg.get_srcSystem() != self._sysid:
                self.counters["other_sources"] += 1  # not the vehicle we were told to fly
                return
            self._sysid, self._known = msg.get_srcSystem(), True
            self._profile = for_heartbeat(msg.autopilot)
            if self._conn is not None:
                self._conn.mav.srcSystem = self._sysid  # speak as the vehicle from now on
        elif not self.healthy:  # back after a silence (reboot?): forget, ask again
            _log.warning("%s: autopilot heard again after silence", self._device)
            for kind in _KEPT:
                self._msgs.pop(kind, None)
            self._spawn(self._request_streams())
        self._last_heartbeat_s = self._clock()
        self._msgs["HEARTBEAT"] = msg
        latest = self._latest
        if latest is not None and (latest.mode, latest.failsafe) != (self.mode, self.failsafe):
            # the newest snapshot says what the heartbeat does (its position keeps its time)
            self._latest = dataclasses.replace(latest, mode=self.mode, failsafe=self.failsafe)
        taken_over = self.mode is not FlightMode.GUIDED and not self._own_mode_change
        if self._stream_task is not None and taken_over:  # a pilot or failsafe: let go
            self._silence_s = self._guard.silence()
            _log.warning("%s: left velocity control (%s; setpoints silent %.1f s before)",
                         self._device, self.mode, self._silence_s)  # fmt: skip
            self._cancel_stream()

    @property
    def failsafe(self) -> bool:
        """The heartbeat's system status says a failsafe acts (PX4: CRITICAL)."""
        hb = self._msgs.get("HEARTBEAT")
        return bool(hb and hb.system_status in _FAILSAFE_STATES)

    @property
    def rc_link(self) -> bool | None:
        """A pilot's RC receiver is present and healthy (SYS_STATUS), None before it."""
        status = self._msgs.get("SYS_STATUS")
        if status is None:
            return None
        seen = status.onboard_control_sensors_present & status.onboard_control_sensors_health
        return bool(seen & _RC)

    def _publish(self, gpi: Any) -> None:
        self._latest = telemetry_from(
            gpi, self._msgs, self.armed, self.mode, self._settings.origin, self._clock(),
            failsafe=self.failsafe, rc_link=self.rc_link,
        )  # fmt: skip
        self._broadcast.publish(self._latest)
