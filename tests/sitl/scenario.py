"""The steps every SITL fleet flies, judged on the autopilots' own reports.

Each step returns what it measured (for the closing figures), and asserts the behaviour
the issue names: take-off at the first ``on_ground``, the lattice and the orbits, a
SIGKILLed agent's drone stopping on the autopilot's own failsafe, a restarted agent
rejoining, landing.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from swarmctl.config import load_config
from swarmctl.core.forces import circle_step_length
from tests.sitl.flight import Orbit, SitlFlight, Stop, fit_orbit, stopping, wait


@dataclass
class Measured:
    """Figures a SITL module reports (printed by the tests, quoted in the closing note)."""

    boot_to_takeoff_s: float = math.nan
    orbits: list[Orbit] | None = None
    stop: Stop | None = None


def takeoff_at_first_on_ground(flight: SitlFlight, booted_at: float, timeout_s: float) -> float:
    """Wait for every drone to be ``on_ground`` in ``gcs status`` (the agent says it can
    arm), send ``gcs takeoff --all`` at once, and require it to succeed; seconds from the
    autopilots' start to the answer."""
    n = len(flight.vehicles)

    def ready() -> bool:  # a connecting agent publishes nothing; auto_takeoff may be up
        phases = flight.phases()
        return len(phases) == n and "connecting" not in phases.values()

    wait(ready, timeout_s, "every drone on_ground in gcs status", step_s=0.3)
    done = flight.gcs("takeoff", "--all", timeout_s=120)
    assert done.returncode == 0, f"takeoff --all: {done.stdout} {done.stderr}"
    return time.monotonic() - booted_at


def climbed(flight: SitlFlight, altitude_m: float, timeout_s: float) -> None:
    """Every vehicle armed and at least ``altitude_m`` above home, by its own reports."""

    def up() -> bool:
        for i, sysid in enumerate(flight.sysids):
            v, last = flight.observer.vehicle(sysid), flight.track(i)
            if not (v.armed and last and last[-1].rel_alt_m >= altitude_m):
                return False
        return True

    wait(up, timeout_s, f"every vehicle armed above {altitude_m:g} m")


def all_monitoring(flight: SitlFlight, timeout_s: float) -> None:
    n = len(flight.vehicles)
    wait(
        lambda: list(flight.phases().values()).count("monitoring") == n,
        timeout_s, "every drone monitoring",
    )  # fmt: skip


def orbit_speed(flight: SitlFlight) -> float:
    """The orbit speed the VF scheme commands: Dist_C / dT_m (eq. 9)."""
    params = load_config(flight.config).vf_params()
    return circle_step_length(params) / params.dt


def lap_s(flight: SitlFlight) -> float:
    config = load_config(flight.config)
    return 2 * math.pi * config.vf.circle_radius_m / orbit_speed(flight)


def orbits(flight: SitlFlight, window_s: float) -> list[Orbit]:
    """Each vehicle's circle over the last ``window_s`` (its own positions and speeds)."""
    since = time.monotonic() - window_s
    out = []
    for i in range(len(flight.vehicles)):
        track = flight.track(i, since)
        points = np.array([flight.position(s) for s in track])
        out.append(fit_orbit(points, [s.speed_h for s in track]))
    return out


def formed(
    flight: SitlFlight, rho: float, tolerance: float = 0.15, seen: list | None = None
) -> list[Orbit] | None:
    """The orbits of the last lap, if every centre's nearest neighbour stands rho away
    within ``tolerance`` (the lattice criterion of tests/integration/test_agents.py);
    else None. ``seen`` collects every look, for the failure message."""
    found = orbits(flight, lap_s(flight))
    if seen is not None:
        seen.append(found)
    for a in found:
        nearest = min(math.dist(a.centre, b.centre) for b in found if b is not a)
        if abs(nearest - rho) > tolerance * rho:
            return None
    return found


def lattice_and_orbits(flight: SitlFlight, timeout_s: float) -> list[Orbit]:
    """The lattice forms and every vehicle flies R_circle at the orbit speed (10%)."""
    config = load_config(flight.config)
    seen: list[list[Orbit]] = []
    try:
        found = wait(lambda: formed(flight, config.vf.rho_m, seen=seen), timeout_s, "the lattice",
                     step_s=2.0)  # fmt: skip
    except AssertionError as err:
        raise AssertionError(f"{err}; last orbits seen: {seen[-1] if seen else None}") from None
    # the orbits of a settled lattice: a lap whose centres stand still (a drifting centre
    # widens a circle fit)
    def settled() -> list[Orbit] | None:
        time.sleep(lap_s(flight) / 2)
        now = orbits(flight, lap_s(flight))
        still = all(math.dist(a.centre, b.centre) < 2.0 for a, b in zip(found, now, strict=True))
        found[:] = now
        return now if still else None

    found = wait(settled, timeout_s, "a settled lattice", step_s=0.0)
    r, v = config.vf.circle_radius_m, orbit_speed(flight)
    for i, orbit in enumerate(found):
        assert abs(orbit.radius_m - r) <= 0.1 * r, f"drone {i}: {orbit} (R_circle {r:g})"
        assert abs(orbit.speed_m_s - v) <= 0.1 * v, f"drone {i}: {orbit} (orbit speed {v:g})"
    return found


def killed_agent_stops(flight: SitlFlight, i: int, stopped_within_s: float) -> Stop:
    """SIGKILL agent ``i`` while its drone orbits; the autopilot brakes within 1.2 s of
    the last setpoint and is below 0.5 m/s within ``stopped_within_s`` (its own reports)."""
    wait(lambda: flight.track(i) and flight.track(i)[-1].speed_h > 3.0, 30, "flying fast")
    killed = flight.kill_agent(i)
    time.sleep(stopped_within_s + 2.0)
    stop = stopping(flight, i, killed)
    assert stop.braking_after_s <= 1.2, stop
    assert stop.stopped_after_s <= stopped_within_s, stop
    return stop


def rejoins(flight: SitlFlight, i: int, timeout_s: float) -> None:
    """A restarted agent takes its (hovering) drone back and flies the scheme again."""
    flight.start_agent(i)
    wait(lambda: flight.phases().get(i) == "monitoring", timeout_s, f"drone {i} monitoring")
    wait(
        lambda: flight.track(i) and flight.track(i)[-1].speed_h > 2.0,
        30, f"drone {i} flying again",
    )  # fmt: skip


def lands(flight: SitlFlight, timeout_s: float) -> None:
    """``gcs land --all``: every autopilot reports itself disarmed and still near home's
    altitude (a disarmed multicopter is on the ground unless it falls; the 1.5 m allows
    the barometer's drift over a flight), and every agent says ``on_ground``."""
    done = flight.gcs("land", "--all", timeout_s=120)
    assert done.returncode == 0, f"land --all: {done.stdout} {done.stderr}"

    def state() -> list[tuple[bool, float, float] | None]:
        out = []
        for i, sysid in enumerate(flight.sysids):
            last = flight.track(i)
            armed = flight.observer.vehicle(sysid).armed
            out.append((armed, round(last[-1].rel_alt_m, 2), last[-1].vd) if last else None)
        return out

    def down() -> bool:
        return all(
            s is not None and not s[0] and s[1] < 1.5 and abs(s[2]) < 0.3 for s in state()
        )

    try:
        wait(down, timeout_s, "every vehicle landed and disarmed")
    except AssertionError as err:
        raise AssertionError(f"{err}; (armed, rel_alt_m, vd) {state()}, "
                             f"phases {flight.phases()}") from None  # fmt: skip
    n = len(flight.vehicles)
    wait(
        lambda: list(flight.phases().values()).count("on_ground") == n,
        20, "every drone on_ground in gcs status",
    )  # fmt: skip
