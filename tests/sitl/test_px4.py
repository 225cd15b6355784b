"""Real PX4 (SITL with SIH, ../shared/px4): three drones, each flown by its own
``swarmctl agent`` process, once over the pymavlink adapter and once over MAVSDK; judged
on PX4's own GCS link. Take-off at the first ``on_ground``, the lattice and orbits
(R_circle and the orbit speed within 10%), a SIGKILLed agent leaving a hovering drone
(COM_OBL_RC_ACT set to Hold by the agent), a restarted agent rejoining, PX4's geofence Hold
left alone, landing, and taking off again after the landing.

The two fleets fly one after the other: flown at once, six PX4 instances and six agents
starve this 2-core machine (take-off took 35-40 s instead of 10-16, orbits degraded)."""

from __future__ import annotations

import statistics
import struct
import time

import pytest

from swarmctl.vehicle.autopilots.px4 import Px4Auto, Px4Main, px4_custom_mode
from tests.sitl import scenario
from tests.sitl.autopilots import M, Px4Fleet, observing
from tests.sitl.flight import SitlFlight, homes, wait

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]
N = 3
HOLD = px4_custom_mode(Px4Main.AUTO, Px4Auto.LOITER)
OVERRIDES = {"agent.altitude_m": 10, "agent.layer_step_m": 2, "agent.layers": 3}
MEASURED: dict[str, scenario.Measured] = {}


@pytest.fixture(scope="module", params=["pymavlink", "mavsdk"])
def fleet(request, px4):
    adapter = request.param
    with Px4Fleet(px4, homes(N)) as autopilots, observing([Px4Fleet.observer_url]) as obs:
        vehicles = [autopilots.agent_url(i, adapter) for i in range(N)]
        sysids = [autopilots.first_instance + i + 1 for i in range(N)]
        overrides = {**OVERRIDES, "gossip.fleet": f"sitl-px4-{adapter}"}
        with SitlFlight(vehicles, obs, sysids, overrides) as flight:
            flight.adapter, flight.booted_at = adapter, autopilots.started_at
            MEASURED[adapter] = scenario.Measured()
            try:
                yield flight
            finally:
                print(f"\nPX4 {adapter}: {MEASURED[adapter]}")
                flight.print_logs(f"PX4 {adapter}")


def test_takeoff_at_the_first_on_ground(fleet):
    took = scenario.takeoff_at_first_on_ground(fleet, fleet.booted_at, timeout_s=90)
    MEASURED[fleet.adapter].boot_to_takeoff_s = took
    scenario.climbed(fleet, 9.0, timeout_s=60)


def test_lattice_forms_and_orbits_keep_their_radius_and_speed(fleet):
    scenario.all_monitoring(fleet, timeout_s=60)
    MEASURED[fleet.adapter].orbits = scenario.lattice_and_orbits(fleet, timeout_s=200)


def test_a_killed_agent_leaves_a_hovering_drone(fleet):
    # PX4's Hold brakes with MPC_ACC_HOR and MPC_JERK_AUTO, which the agent sets at connect
    # (5 m/s^2, 30 m/s^3; PX4's defaults 3 and 4 left it above 0.5 m/s for 5.7 s from a
    # 5.4 m/s orbit): 3.9 s (pymavlink) and 3.2 s (MAVSDK) here, but runs vary by ~1 s
    # (6 and 20: 4.5 and 3.5 s), so the 4 s ArduCopter shows is not yet a bound
    # (docs/real_drones.md has the figures)
    stop = scenario.killed_agent_stops(fleet, 1, stopped_within_s=5.0)
    MEASURED[fleet.adapter].stop = stop
    v = fleet.observer.vehicle(fleet.sysids[1])
    assert v.custom_mode == HOLD, v.modes[-3:]  # PX4's offboard-loss action: Hold
    # hovering, not sinking (PX4's default action, Position mode without RC, sinks at
    # 0.7-0.85 m/s, so >= 2.8 m between the medians of the first and last 2 s of 6 s):
    # the altitude kept within 1.5 m, judged on medians (PX4 SIH's reported altitude has
    # +-1 m steps lasting a few tenths of a second; 1.18 m was seen once in CI)
    time.sleep(6.0)
    later = fleet.track(1, time.monotonic() - 6.0)
    first = statistics.median(s.rel_alt_m for s in later if s.t < later[0].t + 2.0)
    last = statistics.median(s.rel_alt_m for s in later if s.t > later[-1].t - 2.0)
    assert abs(last - first) < 1.5, (first, last)
    # and no longer flying its last setpoint (5 m/s): PX4's Hold keeps creeping back to
    # its hold point for a while, 8-14 s after the kill, at 0.55 m/s in one CI run and at
    # 0.61-0.71 m/s (median 0.66) in another; a drone still flying its setpoint would
    # show 5 m/s
    speeds = [s.speed_h for s in later]
    assert statistics.median(speeds) < 1.0 and max(speeds) < 1.5, speeds[-10:]


def test_a_restarted_agent_rejoins(fleet):
    scenario.rejoins(fleet, 1, timeout_s=90)


def bytewise(value: int) -> float:
    """PX4's integer parameters travel as their bytes in the float (PARAM_ENCODE_BYTEWISE)."""
    return struct.unpack("<f", struct.pack("<i", value))[0]


def test_a_geofence_hold_is_the_autopilots(fleet):
    """PX4's own geofence (GF_MAX_HOR_DIST from home, GF_ACTION 2: Hold) stops drone 2 while
    its agent streams: the agent does not take the Hold back (phase autopilot_failsafe,
    PX4's own word for why), for 10 s, until the operator's command."""
    sysid, obs = fleet.sysids[2], fleet.observer
    v = obs.vehicle(sysid)
    # MAVSDK shows no failsafe flag (heartbeat system status): hands off as ``pilot``
    hands_off = "autopilot_failsafe" if fleet.adapter == "pymavlink" else "pilot"
    wait(lambda: fleet.phases().get(2) == "monitoring", 30, "drone 2 monitoring")
    since = time.monotonic()
    obs.set_param(sysid, "GF_ACTION", bytewise(2), M.MAV_PARAM_TYPE_INT32)
    obs.set_param(sysid, "GF_MAX_HOR_DIST", 1.0, M.MAV_PARAM_TYPE_REAL32)
    try:
        wait(lambda: v.custom_mode == HOLD, 15, "PX4's geofence Hold")
        drone = wait(lambda: next((d for d in fleet.status()["drones"] if d["id"] == 2
                                   and d["phase"] == hands_off), None),
                     15, f"the agent lets go: {hands_off}")  # fmt: skip
        print(f"\nPX4 {fleet.adapter} geofence: {drone['why']!r}; texts "
              f"{[t for at, t in v.texts if at >= since]}")
        assert drone["why"]  # PX4's STATUSTEXT, or the failsafe flag's mode
        held_at = time.monotonic()
        time.sleep(10.0)
        assert [m for t, m in v.modes if t >= held_at] == [] and v.custom_mode == HOLD
        assert fleet.phases().get(2) in ("autopilot_failsafe", "pilot")
    finally:
        obs.set_param(sysid, "GF_MAX_HOR_DIST", 0.0, M.MAV_PARAM_TYPE_REAL32)


def test_lands(fleet):
    scenario.lands(fleet, timeout_s=90)


def test_takes_off_again_after_landing(fleet):
    done = fleet.gcs("takeoff", "--all", timeout_s=120)
    assert done.returncode == 0, f"takeoff --all: {done.stdout} {done.stderr}"
    scenario.climbed(fleet, 9.0, timeout_s=60)
    wait(lambda: set(fleet.phases().values()) <= {"joining", "monitoring"}, 60, "flying again")
