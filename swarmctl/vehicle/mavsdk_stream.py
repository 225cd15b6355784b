"""The MAVSDK adapter's setpoint thread: the guard's velocity, at the stream rate, to PX4.

A thread and not a task, so that a stuck event loop still streams (zero, once the guard
finds the controller stale) instead of leaving MAVSDK to re-send the last live setpoint;
when the process dies both re-sends die with it and PX4's COM_OF_LOSS_T failsafe acts.

Rules, all enforced under one lock so that a zero sent by the loop is never followed by a
live setpoint from the thread:

- sends only while ``active`` (between ``begin()`` and ``end()``/``lose_control()``);
- outside the entry window of ``set_guided`` (``entering``), only while telemetry shows
  OFFBOARD: the first period that shows another mode (a pilot, a failsafe) latches
  ``control_lost``, sends one zero (what MAVSDK re-sends from then on until it sees the
  mode in a heartbeat) and stops, until ``begin()`` is called again;
- one failing period is counted and logged (rate-limited), never the end of the thread;
  the link's supervisor watches ``failure()`` for a dead or silent thread.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from mavsdk.asyncio.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw

from swarmctl.geo import Enu, enu_to_ned
from swarmctl.vehicle.link import SetpointGuard
from swarmctl.vehicle.types import LinkLost, Setpoint

log = logging.getLogger(__name__)
ZERO = Enu(0.0, 0.0, 0.0)


class Throttle:
    """At most one ``ready()`` per ``interval_s`` (for logs in loops that may fail fast)."""

    def __init__(self, interval_s: float) -> None:
        self._interval = interval_s
        self._next = -math.inf

    def ready(self) -> bool:
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + self._interval
        return True


class SetpointStream:
    """Streams ``guard.current()`` through MAVSDK's synchronous Offboard plugin."""

    def __init__(
        self,
        guard: SetpointGuard,
        rate_hz: float,
        in_offboard: Callable[[], bool],
        name: str,
    ) -> None:
        self._guard = guard
        self._period = 1.0 / rate_hz
        self._in_offboard = in_offboard
        self._name = name
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._plugin: Any = None  # mavsdk.plugins.offboard.Offboard (blocking, thread-safe)
        self._thread: threading.Thread | None = None
        self._active = False
        self._entering = False
        self._control_lost = False
        self._yaw_deg = 0.0
        self._last_ok = -math.inf  # time.monotonic() of the last setpoint MAVSDK took
        self._error_log = Throttle(5.0)
        self.sent = 0  # periods sent by the thread
        self.errors = 0  # periods that raised
        self.silence_s = 0.0  # how long no setpoint went out before control was last lost

    # ------------------------------------------------------------------ state
    @property
    def active(self) -> bool:
        return self._active

    @property
    def control_lost(self) -> bool:
        """Someone else took the vehicle out of OFFBOARD (or the stream failed) since the
        last ``begin()``: nothing is streamed until the next one."""
        return self._control_lost

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def yaw_deg(self) -> float:
        return self._yaw_deg

    def failure(self, silent_limit_s: float) -> str | None:
        """Why the stream is not doing its job while active (None when it is)."""
        if not self._active or self._stop.is_set():
            return None
        if not self.alive:
            return "setpoint thread died"
        silent = time.monotonic() - self._last_ok
        if silent > silent_limit_s:
            return f"no setpoint sent for {silent:.1f} s"
        return None

    # ------------------------------------------------------------------ control
    def attach(self, plugin: Any) -> None:
        """Give the thread its plugin and start it (once per link)."""
        self._plugin = plugin
        self.ensure_thread()

    def ensure_thread(self) -> None:
        """(Re)start the thread if it is not running (a dead one is replaced)."""
        if self.alive or self._stop.is_set():
            return
        if self._thread is not None:
            log.warning("%s: restarting the setpoint thread", self._name)
        self._thread = threading.Thread(target=self._run, name="mavsdk-setpoints", daemon=True)
        self._thread.start()

    def begin(self, yaw_deg: float) -> None:
        """Start streaming (entry window open) with the yaw to hold."""
        with self._lock:
            self._yaw_deg = yaw_deg
            self._control_lost = False
            self._entering = True
            self._last_ok = time.monotonic()
            self._active = True

    def entered(self) -> None:
        """Close the entry window: from now on only OFFBOARD is ours."""
        self._entering = False

    def end(self) -> None:
        """Stop streaming by our own choice (hold, land, close...)."""
        self._active = self._entering = False

    def lose_control(self, why: str) -> None:
        """Stop streaming and latch ``control_lost`` (until the next ``begin()``)."""
        with self._lock:
            self._lose_locked(why)

    def _lose_locked(self, why: str) -> None:
        if self._active:
            self.silence_s = self._guard.silence()
            log.warning("%s: velocity control lost (%s): setpoints stopped", self._name, why)
        self._active = self._entering = False
        self._control_lost = True
        self._guard.reset()

    def setpoint(self, velocity: Enu) -> VelocityNedYaw:
        """``velocity`` as MAVSDK's NED setpoint, yaw held."""
        ned = enu_to_ned(*velocity)
        return VelocityNedYaw(ned.north, ned.east, ned.down, self._yaw_deg)

    def _send(self, plugin: Any, setpoint: Setpoint) -> None:
        """Velocity only, or velocity with the acceleration feed-forward (MAVSDK has no
        velocity+acceleration call: the position is NaN, which PX4 leaves uncontrolled)."""
        velocity = self.setpoint(setpoint.velocity)
        if setpoint.accel is None:
            plugin.set_velocity_ned(velocity)
            return
        a = enu_to_ned(*setpoint.accel)
        nowhere = PositionNedYaw(math.nan, math.nan, math.nan, self._yaw_deg)
        plugin.set_position_velocity_acceleration_ned(
            nowhere, velocity, AccelerationNed(a.north, a.east, a.down)
        )

    def send_now(self, velocity: Enu | None = None) -> None:
        """One setpoint now (the guard's, or ``velocity``), active or not (blocking: run
        it off the loop); raises."""
        with self._lock:
            if self._plugin is None:
                raise LinkLost("setpoint stream closed")
            setpoint = self._guard.current() if velocity is None else Setpoint(velocity)
            self._send(self._plugin, setpoint)
            self._guard.sent()
            self._last_ok = time.monotonic()

    def stop(self) -> None:
        """Stop streaming and tell the thread to end (for good: the link is closing)."""
        self.end()
        self._stop.set()

    def release(self) -> bool:
        """Drop the plugin if nothing of ours can be inside it (the thread has ended and no
        send is running); non-blocking, so call it again until True (or give up: leak)."""
        if self.alive or not self._lock.acquire(blocking=False):
            return False
        try:
            self._plugin = None
        finally:
            self._lock.release()
        return True

    # ------------------------------------------------------------------ thread
    def _run(self) -> None:
        due = time.monotonic()
        while not self._stop.wait(max(0.0, due - time.monotonic())):
            due = max(due + self._period, time.monotonic())  # late (stall): no catch-up burst
            try:
                self._tick()
            except Exception as e:  # one bad period, never the end of the stream
                self.errors += 1
                if self._error_log.ready():
                    log.warning(
                        "%s: setpoint not sent (%d failed periods so far): %r",
                        self._name,
                        self.errors,
                        e,
                    )

    def _tick(self) -> None:
        with self._lock:
            plugin = self._plugin
            if plugin is None or not self._active:
                return
            if not self._entering and not self._in_offboard():
                self._lose_locked("the vehicle left OFFBOARD")
                plugin.set_velocity_ned(self.setpoint(ZERO))  # what MAVSDK repeats from now
                return
            self._send(plugin, self._guard.current())
            self._guard.sent()
            self._last_ok = time.monotonic()
            self.sent += 1
