"""The vehicle port: one async interface over pymavlink, MAVSDK and an in-memory fake.

``open_link(url, settings)`` picks the adapter from the connection string's scheme:

==================================  =================================================
``udpout:HOST:PORT``, ``udpin:``,   pymavlink (``PymavlinkLink``), the string passed to
``udp:``, ``tcp:``, ``tcpin:``,     ``mavutil.mavlink_connection`` as pymavlink spells
``serial:/dev/ttyX,BAUD``           it (``serial:`` is stripped)
``mavsdk:URL``                      MAVSDK 4.x (``MavsdkLink``), URL as MAVSDK spells it,
                                    e.g. ``mavsdk:udpout://127.0.0.1:14540``
``fake:``                           in-memory vehicle (``FakeLink``) for unit tests
==================================  =================================================

Shared by every adapter: the setpoint guard (speed clamp and stale-controller watchdog)
and the telemetry broadcast.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Protocol

from swarmctl.geo import Enu
from swarmctl.vehicle.settings import LinkSettings
from swarmctl.vehicle.types import (
    Autopilot,
    CommandDenied,
    FailsafeCheck,
    LossHold,
    Setpoint,
    Telemetry,
)

Clock = Callable[[], float]
SILENCE_WINDOW_S = 3.0  # a setpoint silence this recent may be what made the autopilot take over
NOTICE_S = 5.0  # an autopilot warning this recent may say why it took over
MODE_RETRY_S = 1.5  # a mode change accepted but not shown this long is asked for again (PX4)


class VehicleLink(Protocol):
    """One autopilot, driven in the swarm frame. Every wait has a deadline."""

    @property
    def autopilot(self) -> Autopilot: ...

    @property
    def system_id(self) -> int: ...

    @property
    def latest(self) -> Telemetry | None: ...

    @property
    def streaming(self) -> bool:
        """Velocity control is on: set_guided() succeeded and nobody (pilot, failsafe) has
        taken the vehicle out of GUIDED/OFFBOARD since. Setpoints are ignored otherwise."""
        ...

    @property
    def healthy(self) -> bool:
        """The vehicle is being heard: its heartbeat (pymavlink), or MAVSDK's connection
        plus any telemetry (MAVSDK), within heartbeat_timeout_s. A GPS loss is not a link
        loss."""
        ...

    @property
    def loss_hold(self) -> LossHold | None:
        """Where the autopilot goes by itself when the setpoints stop (its profile's)."""
        ...

    @property
    def silence_s(self) -> float:
        """The longest the setpoint stream was silent in the SILENCE_WINDOW_S before the
        vehicle last left velocity control by someone else's doing (0 before that): the
        agent's own stall, when that is what made the autopilot take over."""
        ...

    @property
    def notice(self) -> str:
        """The autopilot's newest warning (STATUSTEXT of warning severity or worse) of the
        last NOTICE_S, '' if none: why a failsafe of its own acts."""
        ...

    async def connect(self, timeout_s: float) -> None:
        """Open the link and wait for the autopilot's heartbeat (NoHeartbeat)."""

    async def wait_ready(self, timeout_s: float) -> None:
        """Wait until the vehicle can arm in the mode the agent flies (GUIDED/OFFBOARD):
        position estimate, home, pre-arm checks, its mode known (NotReady names what is
        missing)."""

    async def set_guided(self) -> None:
        """Enter external velocity control: ArduPilot GUIDED, PX4 OFFBOARD (streaming)."""

    async def arm(self) -> None: ...

    async def takeoff(self, altitude_m: float) -> None:
        """Climb to ``altitude_m`` above home; returns when there (CommandTimeout)."""

    def set_velocity_enu(
        self, east: float, north: float, up: float, accel: Enu | None = None
    ) -> None:
        """The controller's newest velocity (m/s, swarm frame) and, optionally, the
        acceleration that goes with it (feed-forward, m/s^2); streamed, clamped and
        replaced by zero if not refreshed within setpoint_timeout_s."""

    async def ensure_failsafe(self, apply: bool) -> list[FailsafeCheck]:
        """Read the autopilot's own failsafe parameters this controller relies on (its
        offboard/guided timeouts: what stops the drone when the agent dies) and, with
        ``apply``, set those that differ. Never raises for a refused or unreadable
        parameter: the checks say so."""
        ...

    async def hold(self) -> None: ...

    async def land(self) -> None: ...

    async def rtl(self) -> None: ...

    async def disarm(self) -> None: ...

    def telemetry(self) -> AsyncIterator[Telemetry]:
        """Snapshots as they arrive; ends when the link closes."""
        ...

    async def close(self) -> None:
        """Stop streaming, close sockets. Idempotent."""


class SetpointGuard:
    """The setpoint the stream sends: the controller's newest, clamped, or zero if stale.

    A controller that stops refreshing its setpoint (crashed task, stuck loop) must never
    leave the drone flying the last one: after ``timeout_s`` the guard answers zero
    velocity and no feed-forward.
    """

    ZERO = Setpoint(Enu(0.0, 0.0, 0.0))

    def __init__(self, settings: LinkSettings, clock: Clock) -> None:
        self._settings = settings
        self._clock = clock
        # (setpoint, time set) replaced as one object, so a stream thread reading it while
        # the controller writes never pairs a new setpoint with an old time
        self._entry: tuple[Setpoint, float] = (self.ZERO, -math.inf)
        self.stale_periods = 0  # how many stream periods fell back to zero
        self._sent: deque[float] = deque(maxlen=256)  # when the stream sent (its clock)

    def set(self, east: float, north: float, up: float, accel: Enu | None = None) -> None:
        values = (east, north, up, *(accel or ()))
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"setpoint must be finite, got {values}")
        s = self._settings
        velocity = Enu(*_clamp_h(east, north, s.max_speed_m_s), _clamp(up, s.max_climb_m_s))
        if accel is not None:  # horizontal feed-forward only: the climb is velocity-held
            accel = Enu(*_clamp_h(accel.east_m, accel.north_m, s.max_accel_m_s2), 0.0)
        self._entry = (Setpoint(velocity, accel), self._clock())

    def reset(self) -> None:
        """Forget the setpoint (on leaving velocity control)."""
        self._entry = (self.ZERO, -math.inf)

    def sent(self) -> None:
        """The stream sent a setpoint now (safe to call from a stream thread)."""
        self._sent.append(self._clock())

    def silence(self, window_s: float = SILENCE_WINDOW_S) -> float:
        """The longest gap between sends, and since the last one, that ended in the last
        ``window_s`` (0 if it never sent): how long the autopilot heard nothing from us."""
        now, times = self._clock(), list(self._sent)
        if not times:
            return 0.0
        gaps = [b - a for a, b in itertools.pairwise(times) if b >= now - window_s]
        return max([*gaps, now - times[-1]])

    def current(self) -> Setpoint:
        """What to send now (safe to call from a stream thread)."""
        setpoint, updated = self._entry
        if self._clock() - updated <= self._settings.setpoint_timeout_s:
            return setpoint
        self.stale_periods += 1
        return self.ZERO


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def _clamp_h(east: float, north: float, limit: float) -> tuple[float, float]:
    """(east, north) scaled down to at most ``limit`` in length."""
    norm = math.hypot(east, north)
    scale = min(1.0, limit / norm) if norm > 0 else 1.0
    return east * scale, north * scale


class Broadcast:
    """Latest-first fan-out of telemetry to any number of async readers."""

    def __init__(self, depth: int = 8) -> None:
        self._queues: set[asyncio.Queue[Telemetry | None]] = set()
        self._depth = depth
        self._closed = False

    def publish(self, item: Telemetry) -> None:
        for q in self._queues:
            if q.full():  # a slow reader loses the oldest snapshot, not the newest
                q.get_nowait()
            q.put_nowait(item)

    def close(self) -> None:
        self._closed = True
        for q in self._queues:
            if q.full():
                q.get_nowait()
            q.put_nowait(None)

    async def stream(self) -> AsyncIterator[Telemetry]:
        q: asyncio.Queue[Telemetry | None] = asyncio.Queue(self._depth)
        if self._closed:
            return
        self._queues.add(q)
        try:
            while (item := await q.get()) is not None:
                yield item
        finally:
            self._queues.discard(q)


LinkFactory = Callable[[str, LinkSettings, Clock], VehicleLink]

# scheme -> "module:class"; imported on first use, so that a pymavlink-only agent never
# loads MAVSDK's native library (and the other way round)
SCHEMES: dict[str, str] = {
    **dict.fromkeys(
        ("udpout", "udpin", "udp", "tcp", "tcpin", "serial"),
        "swarmctl.vehicle.pymavlink_link:PymavlinkLink",
    ),
    "mavsdk": "swarmctl.vehicle.mavsdk_link:MavsdkLink",
    "fake": "swarmctl.vehicle.fake:FakeLink",
}


def open_link(url: str, settings: LinkSettings, clock: Clock | None = None) -> VehicleLink:
    """The adapter for ``url``'s scheme (see the module docstring); not yet connected."""
    import importlib
    import time

    scheme, sep, _ = url.partition(":")
    target = SCHEMES.get(scheme.lower()) if sep else None
    if target is None:
        known = ", ".join(sorted(SCHEMES))
        raise ValueError(f"vehicle connection {url!r}: unknown scheme (known: {known})")
    module, cls = target.split(":")
    factory: LinkFactory = getattr(importlib.import_module(module), cls)
    return factory(url, settings, clock or time.monotonic)


async def arm_explained(
    arm: Callable[[], Awaitable[None]], texts: StatusTexts, clock: Clock
) -> None:
    """``arm()``; a refusal carries the autopilot's own reason when it gave one (the
    STATUSTEXT that follows its answer), for both adapters."""
    asked = clock()
    try:
        await arm()
    except CommandDenied as refused:
        await asyncio.sleep(0.1)  # the autopilot's reason follows its ACK
        reason = texts.arm_reason(asked)
        if reason:
            raise CommandDenied(refused.command, refused.result, reason) from None
        raise


class StatusTexts:
    """The autopilot's recent STATUSTEXTs, for both adapters: the one that explains a
    refused arm ("Arm: Need Position Estimate", "Arming denied: ...", "PreArm: ...")."""

    WINDOW_S = 3.0  # a text this much older than the arm request does not explain it
    ARM_TEXTS = ("arm", "prearm", "pre-arm", "preflight")  # how they start (lower case)

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self._texts: deque[tuple[float, str]] = deque(maxlen=16)  # (link time, text)
        self._warning: tuple[float, str] = (-math.inf, "")  # the newest warning or worse

    def add(self, text: str, warning: bool = False) -> None:
        self._texts.append((self._clock(), text))
        if warning:
            self._warning = (self._clock(), text)

    @property
    def notice(self) -> str:
        """The newest warning of the last NOTICE_S, or ''."""
        at, text = self._warning
        return text if self._clock() - at <= NOTICE_S else ""

    def arm_reason(self, since: float) -> str:
        """The newest word on arming since ``since`` (less WINDOW_S), or ''."""
        for at, text in reversed(self._texts):
            if at >= since - self.WINDOW_S and text.lower().startswith(self.ARM_TEXTS):
                return text
        return ""
