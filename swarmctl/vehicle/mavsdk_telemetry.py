"""MAVSDK telemetry for the MAVSDK adapter: subscriptions, state, snapshots.

Every stream the link needs is followed in its own task; a bad item is counted and
skipped, a failed subscription is taken out again after a pause, so telemetry never
stops silently. Positions go through pymap3d against the fleet origin.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, replace
from typing import Any

from mavsdk.asyncio import System
from mavsdk.asyncio.plugins import telemetry as mt

from swarmctl.core.georef import Attitude
from swarmctl.geo import Enu, GeoOrigin, geodetic_to_enu, ned_to_enu
from swarmctl.vehicle.link import Broadcast, Clock, StatusTexts
from swarmctl.vehicle.mavlink_telemetry import ATTITUDE_WITHIN_MS
from swarmctl.vehicle.mavsdk_stream import ZERO, Throttle
from swarmctl.vehicle.types import FlightMode, LandedState, Telemetry

log = logging.getLogger(__name__)
Spawn = Callable[[Awaitable[None]], None]
_RESUBSCRIBE_S = 1.0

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
_T = mt.StatusTextType
_QUIET_TEXTS = frozenset({_T.DEBUG, _T.INFO, _T.NOTICE})  # logged at debug level

ATTITUDE_WITHIN_S = ATTITUDE_WITHIN_MS / 1000.0  # as the pymavlink link takes it


@dataclass(slots=True)
class VehicleState:
    """What the subscriptions last reported (NaN / None when not heard yet)."""

    heard_at: float = -math.inf  # link clock: last telemetry of any kind
    position_at: float = -math.inf  # link clock: last global position
    connected: bool = False  # MAVSDK's view of the connection
    latest: Telemetry | None = None

    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan
    alt_rel_m: float = math.nan
    velocity: Enu = ZERO
    heading_deg: float = math.nan
    armed: bool = False
    armed_heard: bool = False  # the armed state has been reported at least once
    mode: FlightMode = FlightMode.UNKNOWN
    landed: LandedState = LandedState.UNKNOWN
    battery_remaining: float = math.nan
    battery_voltage_v: float = math.nan
    gps_fix: int = 0
    satellites: int = 0
    rc_link: bool | None = None  # MAVSDK's RC status: a transmitter is heard
    attitude: Attitude | None = None
    attitude_at: float = -math.inf  # link clock


class TelemetryFollower:
    """Keeps ``state`` current from MAVSDK's streams and publishes a snapshot per position."""

    def __init__(
        self,
        state: VehicleState,
        origin: GeoOrigin,
        clock: Clock,
        url: str,
        closed: Callable[[], bool],
    ) -> None:
        self._state, self._origin, self._clock, self._url = state, origin, clock, url
        self._closed = closed
        self.broadcast = Broadcast()
        self.bad_items = 0  # telemetry items that could not be applied
        self._bad_log = Throttle(5.0)
        self.texts = StatusTexts(clock)

    def start(self, tel: mt.TelemetryAsync, system: System, spawn: Spawn) -> None:
        """Follow every stream the link needs, each in its own task."""
        s = self._state

        def position(p: mt.Position) -> None:
            s.lat_deg, s.lon_deg = p.latitude_deg, p.longitude_deg
            s.alt_m, s.alt_rel_m = p.absolute_altitude_m, p.relative_altitude_m
            s.position_at = self._clock()
            self._publish()

        def velocity(v: mt.VelocityNed) -> None:
            s.velocity = ned_to_enu(v.north_m_s, v.east_m_s, v.down_m_s)

        def battery(b: mt.Battery) -> None:
            s.battery_remaining = b.remaining_percent / 100.0  # MAVSDK: 0..100, NaN unknown
            s.battery_voltage_v = b.voltage_v

        def gps(g: mt.GpsInfo) -> None:
            s.gps_fix, s.satellites = int(g.fix_type), g.num_satellites

        def connected(up: bool) -> None:
            s.connected = up

        def armed(value: bool) -> None:
            s.armed, s.armed_heard = value, True

        def rc(value: mt.RcStatus) -> None:
            s.rc_link = bool(value.is_available)

        def text(value: mt.StatusText) -> None:
            warning = value.type not in _QUIET_TEXTS
            self.texts.add(str(value.text), warning)
            level = logging.WARNING if warning else logging.DEBUG
            log.log(level, "%s says: %s", self._url, value.text)

        def mode(value: mt.FlightMode) -> None:
            s.mode = MODES.get(value, FlightMode.OTHER)
            if s.latest is not None and s.latest.mode is not s.mode:  # the newest says it now
                s.latest = replace(s.latest, mode=s.mode)

        def landed(value: mt.LandedState) -> None:
            s.landed = LANDED.get(value, LandedState.UNKNOWN)

        def heading(h: mt.Heading) -> None:
            s.heading_deg = h.heading_deg

        def attitude(a: mt.EulerAngle) -> None:
            s.attitude = Attitude(math.radians(a.roll_deg), math.radians(a.pitch_deg),
                                  math.radians(a.yaw_deg))  # fmt: skip
            s.attitude_at = self._clock()

        follow: list[tuple[str, Callable[[], AsyncIterator[Any]], Callable[[Any], None]]] = [
            ("position", tel.subscribe_position, position),
            ("velocity", tel.subscribe_velocity_ned, velocity),
            ("heading", tel.subscribe_heading, heading),
            ("attitude", tel.subscribe_attitude_euler, attitude),
            ("armed", tel.subscribe_armed, armed),
            ("flight mode", tel.subscribe_flight_mode, mode),
            ("landed state", tel.subscribe_landed_state, landed),
            ("battery", tel.subscribe_battery, battery),
            ("gps", tel.subscribe_gps_info, gps),
            ("rc status", tel.subscribe_rc_status, rc),
            ("status text", tel.subscribe_status_text, text),
        ]
        for name, sub, apply in follow:
            spawn(self._follow(name, sub, apply))
        spawn(self._follow("connection", system.is_connected_state, connected, heard=False))

    async def _follow(
        self,
        name: str,
        subscribe: Callable[[], AsyncIterator[Any]],
        apply: Callable[[Any], None],
        heard: bool = True,
    ) -> None:
        """Apply every item of a subscription; a bad item is counted and skipped, a
        subscription that fails is taken out again after a pause (until close)."""
        while not self._closed():
            try:
                async for item in subscribe():
                    if heard:  # the vehicle spoke (the connection state is MAVSDK speaking)
                        self._state.heard_at = self._clock()
                    try:
                        apply(item)
                    except Exception as e:
                        self.bad_items += 1
                        if self._bad_log.ready():
                            log.warning(
                                "%s: %s item skipped (%d bad items so far): %r",
                                self._url,
                                name,
                                self.bad_items,
                                e,
                            )
                return  # MAVSDK ended it: the plugin is going away
            except Exception as e:
                if self._closed():
                    return
                level = logging.WARNING if self._bad_log.ready() else logging.DEBUG
                log.log(level, "%s: %s subscription failed (%r); again", self._url, name, e)
                await asyncio.sleep(_RESUBSCRIBE_S)

    def _publish(self) -> None:
        s = self._state
        if not (math.isfinite(s.lat_deg) and math.isfinite(s.lon_deg) and math.isfinite(s.alt_m)):
            return
        fresh = abs(s.attitude_at - s.position_at) <= ATTITUDE_WITHIN_S
        s.latest = Telemetry(
            time_s=s.position_at,
            position=geodetic_to_enu(s.lat_deg, s.lon_deg, s.alt_m, self._origin),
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
            rc_link=s.rc_link,
            # the attitude of this position's moment, or none (a stream that stopped)
            attitude=s.attitude if fresh else None,
        )
        self.broadcast.publish(s.latest)
