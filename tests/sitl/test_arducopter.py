"""Real ArduCopter (SITL, ../shared/sitl): three copters, each flown by its own
``swarmctl agent`` process (drone 2 with ``auto_takeoff``), judged on what each copter
reports on its second link (SERIAL1). The agents start with the copters, so they meet
the EKF still settling: ``gcs takeoff --all`` at the first ``on_ground`` must succeed;
then the lattice and orbits, a relocation followed, a SIGKILLed agent's copter braking on
GUID_TIMEOUT (set by the agent), a restarted agent rejoining, a second ground station's
BRAKE and LOITER left alone by live and restarted agents, landing."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.sitl import scenario
from tests.sitl.autopilots import OBSERVER_SYSID, ArduCopterFleet, M, observing
from tests.sitl.flight import REPO, SitlFlight, homes, wait

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]
N = 3
OVERRIDES = {"agent.altitude_m": 10, "agent.layer_step_m": 2, "agent.layers": 3,
             "gossip.fleet": "sitl-copter"}
MEASURED = scenario.Measured()


@pytest.fixture(scope="module")
def fleet(arducopter):
    with ArduCopterFleet(arducopter, homes(N)) as copters:
        urls = [copters.observer_url(i) for i in range(N)]
        with observing(urls) as obs:
            vehicles = [copters.agent_url(i) for i in range(N)]
            auto = {2: {"agent.auto_takeoff": True}}
            with SitlFlight(vehicles, obs, [1, 2, 3], OVERRIDES, auto) as flight:
                flight.booted_at = copters.started_at
                flight.recording, _ = flight.record()
                try:
                    yield flight
                finally:
                    print(f"\nArduCopter: {MEASURED}")
                    flight.print_logs("ArduCopter")


def test_takeoff_at_the_first_on_ground_and_auto_takeoff(fleet):
    MEASURED.boot_to_takeoff_s = scenario.takeoff_at_first_on_ground(
        fleet, fleet.booted_at, timeout_s=150
    )
    scenario.climbed(fleet, 9.0, timeout_s=60)
    drone2 = fleet.observer.vehicle(3)  # auto_takeoff: armed by its own agent, before the GCS
    others = [fleet.observer.vehicle(s).armed_at for s in (1, 2)]
    assert drone2.armed and drone2.armed_at <= min(others) + 5.0


def test_lattice_forms_and_orbits_keep_their_radius_and_speed(fleet):
    scenario.all_monitoring(fleet, timeout_s=60)
    MEASURED.orbits = scenario.lattice_and_orbits(fleet, timeout_s=150)


def test_relocation_is_followed(fleet):
    start = np.mean([scenario.orbits(fleet, scenario.lap_s(fleet))[i].centre for i in range(N)], 0)
    status = fleet.status()
    root = next(n for n in status["networks"] if n["channel"] == 0)["root"]
    centre = next(d for d in status["drones"] if d["id"] == root)
    to = (centre["cx"] - 25.0, centre["cy"])  # the root's centre, 25 m west
    done = fleet.gcs("relocate", "--channel", "0", "--to", f"{to[0]},{to[1]}")
    assert done.returncode == 0, done.stdout + done.stderr

    def moved() -> bool:
        now = np.mean([o.centre for o in scenario.orbits(fleet, scenario.lap_s(fleet))], 0)
        return start[0] - now[0] >= 20.0 and abs(now[1] - start[1]) < 10.0

    wait(moved, 120, "the network's orbits moved 20+ m west", step_s=3.0)


def test_a_killed_agent_brakes_on_guid_timeout(fleet):
    MEASURED.stop = scenario.killed_agent_stops(fleet, 1, stopped_within_s=3.5)
    v = fleet.observer.vehicle(2)
    assert v.custom_mode == 4 and v.armed  # still GUIDED, stopped: the timeout, not a failsafe


def test_a_restarted_agent_rejoins(fleet):
    scenario.rejoins(fleet, 1, timeout_s=90)


BRAKE, LOITER, MID_THROTTLE = 17, 5, 1500


def test_someone_elses_hold_stands_over_an_agent_restart(fleet):
    """A second ground station (SERIAL1) puts copter 0 in BRAKE, and copter 2 in LOITER with
    the throttle stick held at mid, as a safety pilot would (SITL's own throttle, low,
    makes LOITER descend): each live agent lets go (phase ``pilot``); restarted, neither
    takes its copter back: both modes stand for 30 s, the copters where they were."""
    held = {0: BRAKE, 2: LOITER}
    obs = fleet.observer
    # ArduCopter takes RC overrides only from its own ground station (MAV_GCS_SYSID since
    # 4.7, SYSID_MYGCS before; the other name is unknown there and ignored)
    for name in ("MAV_GCS_SYSID", "SYSID_MYGCS"):
        obs.set_param(fleet.sysids[2], name, OBSERVER_SYSID, M.MAV_PARAM_TYPE_INT16)
    time.sleep(0.5)
    obs.rc_throttle(fleet.sysids[2], MID_THROTTLE)
    for i, mode in held.items():
        obs.set_mode(fleet.sysids[i], mode)
    wait(lambda: all(obs.vehicle(fleet.sysids[i]).custom_mode == m for i, m in held.items()),
         10, "BRAKE and LOITER")  # fmt: skip
    wait(lambda: all(fleet.phases().get(i) == "pilot" for i in held), 10, "the agents let go")
    for i in held:
        fleet.kill_agent(i)
        fleet.start_agent(i)
    since = time.monotonic()
    wait(lambda: all(fleet.phases().get(i) == "pilot" for i in held), 60, "restarted: pilot")
    time.sleep(max(0.0, 30.0 - (time.monotonic() - since)))
    for i, mode in held.items():
        v = obs.vehicle(fleet.sysids[i])
        assert [m for t, m in v.modes if t >= since] == [] and v.custom_mode == mode, v.modes
        track = fleet.track(i, since)
        alt = [s.rel_alt_m for s in track]
        assert max(alt) - min(alt) < 2.0, (i, min(alt), max(alt))  # held where it was
        at = fleet.positions(i, since + 5.0)  # BRAKE's own stop (from ~5 m/s) done by then
        assert np.linalg.norm(at - at[0], axis=1).max() < 3.0, (i, at[0], at[-1])
    assert all(fleet.phases().get(i) == "pilot" for i in held)
    obs.rc_throttle(fleet.sysids[2], None)


def test_lands(fleet):
    scenario.lands(fleet, timeout_s=120)
    assert all(math.isfinite(fleet.observer.vehicle(s).armed_at) for s in (1, 2, 3))
    assert time.monotonic() - fleet.booted_at < 600


def test_the_recorded_flight_is_scored_on_its_own_field_and_time(fleet):
    """``swarmctl analyze`` of this flight's recording: events drawn over the recorded
    flight's own time span and field (the header's), the drones inside that field."""
    recorder = fleet.agents.pop(-1)
    recorder.send_signal(signal.SIGINT)
    recorder.wait(15)
    done = subprocess.run(
        [sys.executable, "-m", "swarmctl.cli", "analyze", str(fleet.recording),
         "--events-model", "static", "--seed", "0", "--json", "--config", str(fleet.config)],
        capture_output=True, text=True, timeout=120, cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    print(f"\nArduCopter flight scored: {result}")
    assert result["in_field"] > 0.9  # the fleet origin puts the homes in the field
    assert result["counts"]["counted"] >= 50  # events over the flight's own time span
    assert result["drones"] == N and result["duration_s"] > 60
