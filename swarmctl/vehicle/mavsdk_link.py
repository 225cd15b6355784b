"""PX4 through MAVSDK 4.x (``mavsdk.asyncio``): ``mavsdk:udpout://127.0.0.1:14540``.

MAVSDK re-sends the last offboard setpoint from its own thread, whatever the controller
does, until ``Offboard.stop()`` or until a heartbeat shows PX4 out of OFFBOARD (and at
least 3 s after ``Offboard.start()``). So the setpoint stream runs on a thread of ours too
(``mavsdk_stream``): it sends the guard's value (zero once the controller is stale) even
when the event loop is stuck, and when the process dies both re-sends die with it and
PX4's offboard-loss failsafe (COM_OF_LOSS_T) takes over. A supervisor task on the loop
commands zero and Hold if that thread dies or stops getting setpoints out.

Velocity control is ours only while PX4 is in OFFBOARD: when someone else (RC pilot,
failsafe) switches mode, the stream stops and stays off until ``set_guided()``; leaving
velocity control never overrides their mode (``Offboard.stop()``, which means Hold, is
only sent while telemetry shows OFFBOARD; land and RTL go there directly, not via Hold).

MAVSDK speaks as the vehicle's system id with the onboard computer's component id (191),
like the pymavlink adapter: ``LinkSettings.vehicle_sysid`` if given, else the id the
autopilot is heard with (MAVSDK fixes its own id when it is created, so a vehicle that is
not system 1 is connected twice: once to learn its id, once as it). Refusals carry the
MAVLink command and MAV_RESULT names the pymavlink adapter uses (``CommandDenied``).
Every call toward the vehicle has a deadline; plugins are destroyed before their Mavsdk
instance, and only once no call is still running inside them (the native library aborts
the process otherwise).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

from mavsdk.asyncio import Autopilot as MavAutopilot
from mavsdk.asyncio import Configuration, Mavsdk, MavsdkConnectionError, System
from mavsdk.asyncio.plugins import telemetry as mt
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError

from swarmctl.geo import Enu
from swarmctl.vehicle.autopilots.base import ParamType
from swarmctl.vehicle.autopilots.px4 import PROFILE as PX4
from swarmctl.vehicle.failsafe import check_failsafe
from swarmctl.vehicle.link import MODE_RETRY_S, Clock, SetpointGuard, arm_explained
from swarmctl.vehicle.mavsdk_stream import ZERO, SetpointStream
from swarmctl.vehicle.mavsdk_telemetry import TelemetryFollower, VehicleState
from swarmctl.vehicle.settings import LinkSettings
from swarmctl.vehicle.types import (
    Autopilot,
    CommandDenied,
    CommandTimeout,
    FailsafeCheck,
    FlightMode,
    LandedState,
    LinkLost,
    LossHold,
    NoHeartbeat,
    NotReady,
    Telemetry,
    VehicleError,
)

log = logging.getLogger(__name__)
T = TypeVar("T")

ONBOARD_COMPUTER = 191  # MAV_COMP_ID_ONBOARD_COMPUTER, the project's component id

# MAVLink command names (as the pymavlink adapter reports them) for CommandDenied.command
ARM_DISARM, TAKEOFF, SET_MODE = "COMPONENT_ARM_DISARM", "NAV_TAKEOFF", "DO_SET_MODE"
LAND, RTL = "NAV_LAND", "NAV_RETURN_TO_LAUNCH"
_SETPOINT, _INTERVAL = "SET_POSITION_TARGET_LOCAL_NED", "SET_MESSAGE_INTERVAL"
# MAVSDK results as MAV_RESULT names (CommandDenied.result), FAILED for any other. MAVSDK
# folds DENIED and TEMPORARILY_REJECTED into COMMAND_DENIED: a PX4 "not now" reads DENIED.
MAV_RESULT = {
    name: mav_result
    for mav_result, names in (
        ("DENIED", "COMMAND_DENIED COMMAND_DENIED_LANDED_STATE_UNKNOWN COMMAND_DENIED_NOT_LANDED"),
        ("DENIED", "INVALID_ARGUMENT NO_SETPOINT_SET"),
        ("TEMPORARILY_REJECTED", "BUSY"),
        ("UNSUPPORTED", "UNSUPPORTED NO_VTOL_TRANSITION_SUPPORT VTOL_TRANSITION_SUPPORT_UNKNOWN"),
    )
    for name in names.split()
}
# MAVSDK results meaning "nobody answered"; everything else is the vehicle saying no
_NO_ANSWER = {"TIMEOUT", "NO_SYSTEM", "CONNECTION_ERROR"}
# results MAVSDK also gives when the vehicle is silent (a parameter write that timed out)
_AMBIGUOUS = {"UNKNOWN", "PARAMETER_ERROR"}
_SILENT_S = 1.5  # nothing heard for this long: the vehicle is not answering (heartbeat 1 Hz)
_POLL_S = 0.05
_SUPERVISE_S = 0.1
_CLOSE_SLACK_S = 3.0  # close() takes at most command_timeout_s + this
_RESUBSCRIBE_S = 1.0


class MavsdkLink:
    """One PX4 vehicle behind the ``VehicleLink`` interface, over MAVSDK."""

    autopilot = Autopilot.PX4
    profile = PX4

    def __init__(self, url: str, settings: LinkSettings, clock: Clock) -> None:
        scheme, _, address = url.partition(":")
        if scheme.lower() != "mavsdk" or "://" not in address:
            raise ValueError(f"MAVSDK connection {url!r}: expected mavsdk:SCHEME://ADDRESS")
        self._url, self._settings, self._clock = address, settings, clock
        self._guard = SetpointGuard(settings, clock)
        self._state = VehicleState()
        self._closed = False
        self._follower = TelemetryFollower(
            self._state, settings.origin, clock, address, lambda: self._closed
        )
        self._system_id = 0
        self._own_ids = (settings.vehicle_sysid or 1, ONBOARD_COMPUTER)
        self._mavsdk: Mavsdk | None = None
        self._system: System | None = None
        self._telemetry: mt.TelemetryAsync | None = None
        self._action: ActionAsync | None = None
        self._offboard: OffboardAsync | None = None
        self._param: ParamAsync | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._inflight: set[asyncio.Future[Any]] = set()
        self._stream = SetpointStream(
            self._guard,
            settings.setpoint_rate_hz,
            lambda: self._state.mode is FlightMode.GUIDED,
            address,
        )
        self._mavsdk_resending = False  # MAVSDK may repeat a setpoint (until offboard.stop())

    # ------------------------------------------------------------------ properties
    @property
    def system_id(self) -> int:
        return self._system_id

    @property
    def own_ids(self) -> tuple[int, int]:
        """(system id, component id) MAVSDK speaks as."""
        return self._own_ids

    @property
    def latest(self) -> Telemetry | None:
        return self._state.latest

    @property
    def healthy(self) -> bool:
        """The vehicle is being heard: MAVSDK sees it connected and some telemetry (any
        kind, heartbeat-borne included) arrived within heartbeat_timeout_s. A GPS loss is
        not a link loss: see ``position_age_s``."""
        age = self._clock() - self._state.heard_at
        return (
            self._state.connected and not self._closed and age <= self._settings.heartbeat_timeout_s
        )

    @property
    def position_age_s(self) -> float:
        """Seconds since the last global position (inf before the first)."""
        return self._clock() - self._state.position_at

    @property
    def streaming(self) -> bool:
        """Velocity control is on: set_guided() succeeded (or is entering) and nobody has
        taken the vehicle out of OFFBOARD since."""
        return self._stream.active

    @property
    def loss_hold(self) -> LossHold | None:
        return self.profile.loss_hold(self._settings)

    @property
    def silence_s(self) -> float:
        return self._stream.silence_s

    @property
    def notice(self) -> str:
        return self._follower.texts.notice

    @property
    def control_lost(self) -> bool:
        """Someone else (pilot, failsafe) left OFFBOARD, or the setpoint stream failed,
        since the last set_guided(): setpoints are ignored until the next one."""
        return self._stream.control_lost

    @property
    def bad_telemetry(self) -> int:
        """Telemetry items that could not be applied (each logged, rate-limited)."""
        return self._follower.bad_items

    @property
    def setpoint_errors(self) -> int:
        """Stream periods that failed (each logged, rate-limited)."""
        return self._stream.errors

    # ------------------------------------------------------------------ connection
    async def connect(self, timeout_s: float) -> None:
        """Open the connection, wait for a PX4 autopilot, subscribe to telemetry."""
        if self._mavsdk is not None:
            raise VehicleError("MavsdkLink.connect called twice")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        try:
            system = await self._discover(timeout_s)
            sysid = await system.get_system_id()
            wanted = self._settings.vehicle_sysid
            if wanted is not None and sysid != wanted:
                raise VehicleError(
                    f"{self._url}: the autopilot heard is system {sysid}, not vehicle_sysid"
                    f" {wanted}"
                )
            if sysid != self._own_ids[0]:
                # MAVSDK's own id is fixed when it is created: speak as the vehicle (one
                # system id per vehicle on a shared network), so open it again with it
                log.info("%s: vehicle is system %d: reconnecting as %d", self._url, sysid, sysid)
                self._destroy_mavsdk()
                self._own_ids = (sysid, ONBOARD_COMPUTER)
                system = await self._discover(max(0.0, deadline - loop.time()))
        except BaseException as e:
            await self.close()
            if isinstance(e, CommandTimeout):
                raise NoHeartbeat(
                    f"{self._url}: no autopilot heartbeat within {timeout_s:g} s"
                ) from None
            if isinstance(e, MavsdkConnectionError):
                raise VehicleError(f"{self._url}: cannot open the connection: {e}") from e
            raise
        self._system, self._state.connected, self._system_id = system, True, sysid
        self._state.heard_at = self._clock()
        self._telemetry = mt.TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        self._param = ParamAsync(system)
        self._start_subscriptions(self._telemetry, system)
        self._stream.attach(self._offboard._plugin)  # blocking plugin: thread-safe
        self._spawn(self._supervise())
        await self._set_rates(self._telemetry)

    async def _discover(self, timeout_s: float) -> System:
        """A Mavsdk speaking as ``own_ids`` on the connection, and the PX4 it hears."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        self._mavsdk = Mavsdk(Configuration.create_manual(*self._own_ids, True))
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
        return system

    def _destroy_mavsdk(self) -> None:
        """Drop a Mavsdk that has no plugins yet (discovery spoke under the wrong id)."""
        if self._mavsdk is not None and not any(not f.done() for f in self._inflight):
            self._mavsdk.destroy()
        self._mavsdk = None

    def _spawn(self, coroutine: Awaitable[None]) -> None:
        task = asyncio.ensure_future(coroutine)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _set_rates(self, tel: mt.TelemetryAsync) -> None:
        """Ask for positions and velocities at telemetry_rate_hz; a refusal is not fatal."""
        rate = self._settings.telemetry_rate_hz
        for name, call in (
            ("position", tel.set_rate_position),
            ("velocity", tel.set_rate_velocity_ned),
        ):
            try:
                await self._call(f"set {name} rate", call(rate), command=_INTERVAL)
            except VehicleError as e:
                log.warning("%s: %s (keeping the vehicle's default rate)", self._url, e)

    def _start_subscriptions(self, tel: mt.TelemetryAsync, system: System) -> None:
        self._follower.start(tel, system, self._spawn)

    def telemetry(self) -> AsyncIterator[Telemetry]:
        return self._follower.broadcast.stream()

    # ------------------------------------------------------------------ calls
    def _plugins(
        self, operation: str, heard: bool = True
    ) -> tuple[mt.TelemetryAsync, ActionAsync, OffboardAsync]:
        """The plugins, or LinkLost: closed, never connected, or (``heard``) silent."""
        tel, action, offboard = self._telemetry, self._action, self._offboard
        if self._closed:
            raise LinkLost(f"{operation}: link closed")
        if tel is None or action is None or offboard is None:
            raise LinkLost(f"{operation}: not connected")
        if heard and not self.healthy:
            timeout_s = self._settings.heartbeat_timeout_s
            raise LinkLost(f"{operation}: vehicle not heard for {timeout_s:g} s: not sent")
        return tel, action, offboard

    async def _call(
        self,
        operation: str,
        call: Awaitable[T],
        timeout_s: float | None = None,
        command: str = "",
    ) -> T:
        """``call`` within a deadline, MAVSDK errors mapped to ours (``command``: the
        MAVLink name a refusal reports).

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
        except (ActionError, OffboardError, mt.TelemetryError, ParamError) as e:
            result = e.result.name
            silent = self._clock() - max(self._state.heard_at, started) > _SILENT_S
            if result in _NO_ANSWER or (result in _AMBIGUOUS and silent):
                raise CommandTimeout(f"{operation}: {result} (vehicle not answering)") from e
            mav_result = MAV_RESULT.get(result, "FAILED")
            raise CommandDenied(command or operation, mav_result, f"{operation}: {result}") from e

    def _done(self, future: asyncio.Future[Any]) -> None:
        self._inflight.discard(future)
        if not future.cancelled():
            future.exception()  # retrieved: a late failure after a timeout is not news

    async def _until(
        self, operation: str, ok: Callable[[], bool], timeout_s: float, what: str
    ) -> None:
        """Wait for ``ok()``: LinkLost once closed, CommandTimeout at the deadline or as
        soon as the vehicle has not been heard for heartbeat_timeout_s."""
        deadline = self._clock() + timeout_s
        while not ok():
            if self._closed:
                raise LinkLost(f"{operation}: link closed while waiting for {what}")
            if not self.healthy:
                silent = self._settings.heartbeat_timeout_s
                raise CommandTimeout(
                    f"{operation}: vehicle silent for over {silent:g} s, {what} not seen"
                )
            if self._clock() > deadline:
                raise CommandTimeout(f"{operation}: {what} not seen within {timeout_s:g} s")
            await asyncio.sleep(_POLL_S)

    # ------------------------------------------------------------------ operations
    async def wait_ready(self, timeout_s: float) -> None:
        """Wait for global position, home, PX4's arming checks (health) and the vehicle's
        mode, armed and landed state (a rejoin decides on them). A PX4 that landed is back
        in OFFBOARD with no setpoints, where it cannot arm: it is put in Hold first."""
        tel, _, _ = self._plugins("wait_ready", heard=False)
        deadline = self._clock() + timeout_s
        missing = ["telemetry"]
        while True:
            if self._closed:
                raise LinkLost("wait_ready: link closed")
            left = deadline - self._clock()
            with contextlib.suppress(CommandTimeout, CommandDenied):
                if self._stranded_in_offboard():
                    await self._leave_stale_offboard()
                h = await self._call("wait_ready: health", tel.health(), min(max(left, 0.1), 2.0))
                s = self._state
                checks = (
                    (self.healthy, "heartbeat"),
                    (h.is_global_position_ok, "global position"),
                    (h.is_home_position_ok, "home position"),
                    (h.is_armable, "pre-arm checks (armable)"),
                    (s.latest is not None, "position telemetry"),
                    (s.mode is not FlightMode.UNKNOWN, "flight mode"),
                    (s.armed_heard, "armed state"),
                    (s.landed is not LandedState.UNKNOWN, "landed state"),
                )
                missing = [name for ok, name in checks if not ok]
            if not missing:
                return
            if self._clock() > deadline:
                raise NotReady(f"not ready after {timeout_s:g} s: missing {', '.join(missing)}")
            await asyncio.sleep(0.2)

    def _stranded_in_offboard(self) -> bool:
        """PX4 after a landing: disarmed, back in OFFBOARD, no setpoint stream of ours."""
        s = self._state
        return s.armed_heard and PX4.stranded(s.armed, s.mode, streaming=False)  # as ever here

    async def _leave_stale_offboard(self) -> None:
        _, action, _ = self._plugins("hold")
        log.info("%s: disarmed in OFFBOARD after landing: Hold", self._url)
        self._stream.end()
        await self._call("hold (leave OFFBOARD)", action.hold(), command=SET_MODE)
        await self._until(
            "hold", lambda: self._state.mode is FlightMode.HOLD, self._settings.mode_timeout_s,
            "HOLD mode",
        )  # fmt: skip

    async def arm(self) -> None:
        """Arm (a PX4 stranded in OFFBOARD after a landing is put in Hold first); a
        refusal says why when PX4 did (its STATUSTEXT)."""
        _, action, _ = self._plugins("arm")
        if self._stranded_in_offboard():
            await self._leave_stale_offboard()
        await arm_explained(
            lambda: self._call("arm", action.arm(), command=ARM_DISARM), self._follower.texts,
            self._clock,
        )  # fmt: skip
        await self._until("arm", lambda: self._state.armed, self._settings.mode_timeout_s, "armed")

    async def ensure_failsafe(self, apply: bool) -> list[FailsafeCheck]:
        """Read (and with ``apply`` set) PX4's offboard-loss parameters (param plugin)."""
        wanted = PX4.failsafe_params(self._settings)
        params = _PluginParams(self)
        return await check_failsafe(params, wanted, apply, self._settings.command_timeout_s)

    async def disarm(self) -> None:
        _, action, _ = self._plugins("disarm")
        deadline = self._clock() + self._settings.command_timeout_s
        await self._leave_velocity_control("disarm", deadline, stop_offboard=True)
        await self._call("disarm", action.disarm(), deadline - self._clock(), ARM_DISARM)
        await self._until(
            "disarm", lambda: not self._state.armed, self._settings.mode_timeout_s, "disarmed"
        )

    async def takeoff(self, altitude_m: float) -> None:
        """Take off to ``altitude_m`` (via MIS_TAKEOFF_ALT, put back afterwards, also when
        the takeoff fails); returns once within altitude_tolerance_m of it."""
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be a positive number, got {altitude_m}")
        _, action, _ = self._plugins("takeoff")
        deadline = self._clock() + self._settings.command_timeout_s
        await self._leave_velocity_control("takeoff", deadline, stop_offboard=False)
        previous = await self._call(
            "takeoff: read MIS_TAKEOFF_ALT",
            action.get_takeoff_altitude(),
            deadline - self._clock(),
            TAKEOFF,
        )
        try:
            await self._call(
                "takeoff: set MIS_TAKEOFF_ALT",
                action.set_takeoff_altitude(altitude_m),
                deadline - self._clock(),
                TAKEOFF,
            )
            await self._call("takeoff", action.takeoff(), deadline - self._clock(), TAKEOFF)
            tol = self._settings.altitude_tolerance_m
            await self._until(
                "takeoff",
                lambda: abs(self._state.alt_rel_m - altitude_m) <= tol,
                self._settings.takeoff_timeout_s,
                f"altitude {altitude_m:g} m +- {tol:g} m",
            )
        finally:
            await self._restore_takeoff_altitude(action, previous)

    async def _restore_takeoff_altitude(self, action: ActionAsync, previous: float) -> None:
        """Put MIS_TAKEOFF_ALT back; a failure is logged, never raised over the takeoff's."""
        if not self.healthy:  # closed or silent: a write would only wait for its timeout
            log.warning("%s: MIS_TAKEOFF_ALT not restored to %g (link down)", self._url, previous)
            return
        try:
            await self._call(
                "takeoff: restore MIS_TAKEOFF_ALT", action.set_takeoff_altitude(previous)
            )
        except VehicleError as e:
            log.warning("%s: MIS_TAKEOFF_ALT not restored to %g: %s", self._url, previous, e)

    async def set_guided(self) -> None:
        """PX4 OFFBOARD: setpoints first (zero until the controller sets one), then start.

        The yaw is the heading at this moment, held while in velocity control (NotReady
        while the vehicle has not reported a heading).
        """
        _, _, offboard = self._plugins("set_guided")
        heading = self._state.heading_deg
        if not math.isfinite(heading):
            raise NotReady("set_guided: no heading from the vehicle yet")
        deadline = self._clock() + self._settings.command_timeout_s
        self._guard.reset()
        self._stream.ensure_thread()
        self._stream.begin(yaw_deg=heading)
        try:
            await self._call(
                "set_guided: first setpoint",
                asyncio.to_thread(self._stream.send_now),
                deadline - self._clock(),
                _SETPOINT,
            )
            self._mavsdk_resending = True
            entered = self._clock() + self._settings.mode_timeout_s
            while True:  # an accepted start that does not show is asked for again
                await self._call(
                    "set_guided: offboard start", offboard.start(),
                    max(0.1, deadline - self._clock()), SET_MODE,
                )  # fmt: skip
                try:
                    await self._until(
                        "set_guided", lambda: self._state.mode is FlightMode.GUIDED,
                        min(MODE_RETRY_S, max(0.0, entered - self._clock())), "OFFBOARD mode",
                    )  # fmt: skip
                    break
                except CommandTimeout:
                    if self._clock() >= entered or not self.healthy:
                        raise
                    log.warning("%s: OFFBOARD accepted but not entered: asking again", self._url)
        except BaseException:
            self._stream.end()
            self._guard.reset()
            if self._mavsdk_resending:  # MAVSDK repeats the last setpoint: make it zero
                with contextlib.suppress(VehicleError):
                    await self._call(
                        "set_guided: zero", asyncio.to_thread(self._stream.send_now, ZERO)
                    )
            raise
        self._stream.entered()

    def set_velocity_enu(
        self, east: float, north: float, up: float, accel: Enu | None = None
    ) -> None:
        if self._stream.control_lost:
            return  # someone else has the vehicle: ignored until set_guided()
        self._guard.set(east, north, up, accel)

    async def hold(self) -> None:
        await self._mode_command("hold", SET_MODE, lambda a: a.hold(), {FlightMode.HOLD})

    async def land(self) -> None:
        await self._mode_command("land", LAND, lambda a: a.land(), {FlightMode.LAND})

    async def rtl(self) -> None:
        modes = {FlightMode.RTL, FlightMode.LAND}
        await self._mode_command("rtl", RTL, lambda a: a.return_to_launch(), modes)

    async def _mode_command(
        self,
        operation: str,
        name: str,
        command: Callable[[ActionAsync], Awaitable[Any]],
        modes: set[FlightMode],
    ) -> None:
        _, action, _ = self._plugins(operation)
        deadline = self._clock() + self._settings.command_timeout_s
        # hold: Offboard.stop() is itself the change to Hold; land/rtl go straight there
        hold = FlightMode.HOLD in modes
        await self._leave_velocity_control(operation, deadline, stop_offboard=hold)
        await self._call(operation, command(action), deadline - self._clock(), name)
        await self._until(
            operation,
            # landing may be over (disarmed, back in Hold) before the mode is seen
            lambda: self._state.mode in modes or (not hold and not self._state.armed),
            self._settings.mode_timeout_s,
            "/".join(sorted(m.name for m in modes)) + " mode",
        )

    async def _leave_velocity_control(
        self, operation: str, deadline: float, stop_offboard: bool
    ) -> None:
        """Stop our stream and zero what MAVSDK may still repeat; then, only with
        ``stop_offboard`` and while telemetry shows OFFBOARD, Offboard.stop() (= Hold).

        Out of OFFBOARD (a pilot or failsafe chose the mode, or we are about to) the mode is
        left alone: MAVSDK stops repeating by itself once a heartbeat shows PX4 out of
        OFFBOARD (and 3 s after the start), and repeats only the zero until then.
        """
        self._stream.end()
        self._guard.reset()
        offboard = self._offboard
        if not self._mavsdk_resending or offboard is None:
            return
        await self._call(
            f"{operation}: zero setpoint",
            asyncio.to_thread(self._stream.send_now, ZERO),
            deadline - self._clock(),
            _SETPOINT,
        )
        if not (stop_offboard and self._state.mode is FlightMode.GUIDED):
            return
        try:
            await self._call(
                f"{operation}: offboard stop", offboard.stop(), deadline - self._clock(), SET_MODE
            )
        except CommandDenied as e:  # the zero is being re-sent: safe; go on with ``operation``
            log.warning("%s: %s", self._url, e)
            return
        self._mavsdk_resending = False

    # ------------------------------------------------------------------ supervision
    async def _supervise(self) -> None:
        """Watch the setpoint thread: dead, or no setpoint out for longer than the guard's
        timeout (MAVSDK would repeat the last one): zero and Hold from the loop."""
        limit = self._settings.setpoint_timeout_s + 0.5
        while not self._closed:
            await asyncio.sleep(_SUPERVISE_S)
            try:
                why = self._stream.failure(limit)
                if why is not None and not self._closed:
                    await self._stream_failed(why)
            except Exception:  # the supervisor must outlive any one failure
                log.exception("%s: setpoint supervisor", self._url)

    async def _stream_failed(self, why: str) -> None:
        log.error("%s: %s while streaming: zero velocity and Hold", self._url, why)
        self._stream.lose_control(why)
        offboard = self._offboard
        if offboard is None:
            return
        with contextlib.suppress(VehicleError):  # the async plugin, not the stream's path
            zero = self._stream.setpoint(ZERO)
            await self._call(
                "stream failure: zero", offboard.set_velocity_ned(zero), None, _SETPOINT
            )
        if self._state.mode is FlightMode.GUIDED:
            try:
                await self._call("stream failure: hold", offboard.stop(), command=SET_MODE)
                self._mavsdk_resending = False
            except VehicleError as e:
                log.error("%s: %s", self._url, e)

    # ------------------------------------------------------------------ teardown
    async def close(self) -> None:
        """Leave velocity control (Hold only if still in OFFBOARD), end subscriptions,
        destroy plugins, then Mavsdk; within command_timeout_s + 3 s. Waits that are still
        running end with LinkLost. Idempotent."""
        if self._closed:
            return
        self._closed = True
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self._settings.command_timeout_s + _CLOSE_SLACK_S
        heard = self._clock() - self._state.heard_at <= self._settings.heartbeat_timeout_s
        if self._mavsdk_resending and self._state.connected and heard:
            with contextlib.suppress(VehicleError):
                await self._leave_velocity_control(
                    "close", self._clock() + self._settings.command_timeout_s, stop_offboard=True
                )
        self._state.connected = False
        self._guard.reset()
        self._stream.stop()
        for task in list(self._tasks):
            task.cancel()
        if self._tasks:
            await asyncio.wait(self._tasks, timeout=max(0.1, deadline - loop.time()))
        while not self._stream.release() and loop.time() < deadline:
            await asyncio.sleep(_POLL_S)
        if self._inflight:  # MAVSDK's own timeouts end these within a few seconds
            await asyncio.wait(self._inflight, timeout=max(0.0, deadline - loop.time()))
        plugins = [
            p for p in (self._telemetry, self._action, self._offboard, self._param) if p is not None
        ]
        self._telemetry = self._action = self._offboard = self._param = None
        running = any(not f.done() for f in (*self._inflight, *self._tasks))
        if running or not self._stream.release():
            log.error("%s: MAVSDK calls still running; leaking the instance", self._url)
        elif self._mavsdk is not None:
            for plugin in plugins:
                plugin.destroy()
            self._mavsdk.destroy()
        self._mavsdk = self._system = None
        self._follower.broadcast.close()


class _PluginParams:
    """``failsafe.Params`` over the link's MAVSDK param plugin (one call per type)."""

    def __init__(self, link: MavsdkLink) -> None:
        self._link = link

    def _plugin(self, name: str) -> ParamAsync:
        link = self._link
        if link._param is None or link._closed:
            raise LinkLost(f"parameter {name}: link closed")
        return link._param

    async def read(self, name: str, ptype: ParamType, timeout_s: float) -> float:
        param = self._plugin(name)
        get = param.get_param_int if ptype is ParamType.INT32 else param.get_param_float
        return float(await self._link._call(f"read {name}", get(name), timeout_s))

    async def write(self, name: str, value: float, ptype: ParamType, timeout_s: float) -> float:
        param = self._plugin(name)
        if ptype is ParamType.INT32:
            put = param.set_param_int(name, int(value))
        else:
            put = param.set_param_float(name, float(value))
        await self._link._call(f"set {name}", put, timeout_s)
        return await self.read(name, ptype, timeout_s)
