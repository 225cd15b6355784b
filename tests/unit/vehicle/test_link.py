"""The shared pieces of every vehicle link, and the in-memory fake, without sockets."""

from __future__ import annotations

import asyncio
import math

import pytest

from swarmctl.geo import Enu, GeoOrigin
from swarmctl.vehicle.link import SCHEMES, Broadcast, SetpointGuard, StatusTexts, open_link
from swarmctl.vehicle.settings import LinkSettings
from swarmctl.vehicle.types import CommandDenied, FlightMode, NoHeartbeat
from tests import virtual_time

SETTINGS = LinkSettings(origin=GeoOrigin(47.4, 8.5, 488.0), max_speed_m_s=15.0, max_climb_m_s=3.0)


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_guard_clamps_speed_and_climb_keeping_the_direction():
    guard = SetpointGuard(SETTINGS, Clock())
    guard.set(30.0, 40.0, -9.0)  # 50 m/s at 53 deg, diving at 9 m/s
    e, n, u = guard.current().velocity
    assert math.hypot(e, n) == pytest.approx(15.0) and e / n == pytest.approx(0.75)
    assert u == -3.0
    guard.set(3.0, 4.0, 1.0)  # within limits: untouched
    assert guard.current().velocity == (3.0, 4.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        guard.set(math.inf, 0.0, 0.0)
    assert guard.current().velocity == (3.0, 4.0, 1.0)  # a bad value does not replace a good one


def test_guard_clamps_the_feed_forward_and_drops_it_with_the_velocity():
    clock = Clock()
    guard = SetpointGuard(SETTINGS, clock)
    guard.set(1.0, 0.0, 0.0)
    assert guard.current().accel is None  # velocity only
    guard.set(1.0, 0.0, 0.5, accel=Enu(0.0, 30.0, 4.0))
    sp = guard.current()
    assert sp.accel == (0.0, SETTINGS.max_accel_m_s2, 0.0)  # horizontal only, clamped
    with pytest.raises(ValueError, match="finite"):
        guard.set(1.0, 0.0, 0.0, accel=Enu(math.nan, 0.0, 0.0))
    clock.now += SETTINGS.setpoint_timeout_s + 0.01
    assert guard.current() == SetpointGuard.ZERO and guard.current().accel is None


def test_guard_falls_back_to_zero_when_the_controller_goes_quiet():
    clock = Clock()
    guard = SetpointGuard(SETTINGS, clock)
    assert guard.current().velocity == (0.0, 0.0, 0.0)  # nothing set yet: zero
    guard.set(5.0, 0.0, 0.0)
    clock.now += SETTINGS.setpoint_timeout_s
    assert guard.current().velocity == (5.0, 0.0, 0.0)  # exactly at the timeout: still fresh
    clock.now += 0.01
    stale_before = guard.stale_periods
    assert guard.current().velocity == (0.0, 0.0, 0.0) and guard.stale_periods == stale_before + 1
    guard.set(1.0, 1.0, 0.0)  # a live controller takes over again at once
    assert guard.current().velocity == (1.0, 1.0, 0.0)
    guard.reset()
    assert guard.current().velocity == (0.0, 0.0, 0.0)


def test_broadcast_keeps_the_newest_for_slow_readers_and_ends_on_close():
    async def main():
        b = Broadcast(depth=2)
        got = []

        async def reader():
            async for item in b.stream():
                got.append(item)

        task = asyncio.create_task(reader())
        await asyncio.sleep(0)
        for k in range(5):
            b.publish(k)  # the reader does not run in between: only the last two remain
        b.close()
        await asyncio.wait_for(task, 1.0)
        return got

    assert virtual_time.run(main()) == [4]  # depth 2: 4 and the end marker fit


def test_registry_names_every_scheme_and_refuses_unknown_ones():
    assert {"udpout", "udpin", "tcp", "serial", "mavsdk", "fake"} <= set(SCHEMES)
    with pytest.raises(ValueError, match="unknown scheme"):
        open_link("carrier-pigeon:7", SETTINGS)
    with pytest.raises(ValueError, match="unknown scheme"):
        open_link("udpout", SETTINGS)


def test_fake_vehicle_flies_the_guarded_setpoint():
    async def main():
        clock = Clock()
        link = open_link("fake:home=10,20&manual=1", SETTINGS, clock)
        await link.connect(1.0)
        await link.wait_ready(1.0)
        await link.arm()
        takeoff = asyncio.create_task(link.takeoff(5.0))
        for _ in range(10):
            await asyncio.sleep(0.03)  # let takeoff() look, then move the vehicle on
            clock.now += 0.5
            link.step(0.5)
        await asyncio.wait_for(takeoff, 1.0)
        assert link.latest.altitude_rel_m == pytest.approx(5.0)
        assert link.latest.position[:2] == (10.0, 20.0)
        await link.set_guided()
        link.set_velocity_enu(100.0, 0.0, 0.0)  # clamped to 15 m/s
        clock.now += 1.0
        t = link.step(1.0)
        assert t.position.east_m == pytest.approx(25.0) and t.mode is FlightMode.GUIDED
        clock.now += 2.0  # the controller went quiet: the fake stops like a real link
        t = link.step(2.0)
        assert t.position.east_m == pytest.approx(25.0)
        with pytest.raises(CommandDenied, match="in the air"):
            await link.disarm()
        await link.close()

    virtual_time.run(main())


def test_fake_vehicle_can_refuse_and_stay_silent():
    async def main():
        link = open_link("fake:deny=arm", SETTINGS)
        await link.connect(1.0)
        with pytest.raises(CommandDenied, match="arm refused"):
            await link.arm()
        await link.close()
        silent = open_link("fake:silent=1", SETTINGS)
        with pytest.raises(NoHeartbeat):
            await silent.connect(0.05)

    virtual_time.run(main())


def test_the_guard_knows_how_long_the_stream_was_silent():
    """The longest gap between sends in the last 3 s, and since the last one: what tells
    the agent's own stall from someone else's mode change."""
    clock = Clock()
    guard = SetpointGuard(SETTINGS, clock)
    assert guard.silence() == 0.0  # never sent: no silence of ours
    for _ in range(20):  # 10 Hz
        guard.sent()
        clock.now += 0.1
    assert guard.silence() == pytest.approx(0.1)
    clock.now += 0.7  # the process stalled
    guard.sent()
    clock.now += 0.05
    assert guard.silence() == pytest.approx(0.8)
    clock.now += 3.0  # the stall is old news, but nothing was sent since
    assert guard.silence() == pytest.approx(3.05)
    guard.sent()
    clock.now += 0.1
    guard.sent()
    assert guard.silence() == pytest.approx(3.05)  # the gap ended within the window
    clock.now += 3.1
    guard.sent()
    assert guard.silence() == pytest.approx(3.1)


def test_the_newest_warning_is_the_notice_for_a_while():
    clock = Clock()
    texts = StatusTexts(clock)
    texts.add("Takeoff detected")  # info: not a notice
    assert texts.notice == ""
    texts.add("Geofence violated", warning=True)
    texts.add("Landing detected")
    assert texts.notice == "Geofence violated"
    clock.now += 5.1
    assert texts.notice == ""  # too old to say why anything happens now
