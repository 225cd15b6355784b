"""The control loops' state (swarmctl.agent.controller) on injected times: what a force
update leaves for the safety loop, and when the safety loop stops flying it."""

from __future__ import annotations

import dataclasses
import math

import msgspec
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.agent.control import Own, RootView
from swarmctl.agent.controller import Controller
from swarmctl.config import load_config
from swarmctl.geo import Enu
from swarmctl.gossip.messages import NodeState, Role
from swarmctl.vehicle.types import FlightMode, LandedState, Telemetry

CONFIG = load_config("configs/live.yaml")
BOX = CONFIG.field_box()
MID = ((BOX.x_min + BOX.x_max) / 2, (BOX.y_min + BOX.y_max) / 2)


MONO = [50.0]  # the monotonic clock the controllers run on


def controller(params=None, orbit_gain: float | None = None) -> Controller:
    settings = CONFIG.agent
    if orbit_gain is not None:
        settings = msgspec.structs.replace(settings, orbit_gain=orbit_gain)
    params = params or CONFIG.flown_params()
    MONO[0] = 50.0
    return Controller(0, params, BOX, settings, CONFIG.link.max_climb_m_s, lambda: MONO[0])


def telemetry(mono: float, pos=MID, alt: float = 20.0) -> Telemetry:
    return Telemetry(
        time_s=mono, position=Enu(pos[0], pos[1], alt), altitude_rel_m=alt,
        velocity=Enu(0.0, 0.0, 0.0), heading_deg=0.0, armed=True, mode=FlightMode.GUIDED,
        landed=LandedState.IN_AIR, battery_remaining=0.9, battery_voltage_v=16.0, gps_fix=3,
        satellites=12,
    )  # fmt: skip


ROOT = Own(id=0, channel=0, is_root=True, pos=MID, centre=MID)


def test_a_force_update_is_remembered_for_the_safety_loop():
    c = controller()
    assert c.centre is None and c.update is None
    upd = c.step(ROOT, [], RootView(MID, None), now=1000.0)
    assert c.centre == upd.centre and c.cohesion == upd.cohesion == CONFIG.vf.c_max
    assert c.velocity == upd.velocity and math.hypot(*c.velocity) > 1.0  # a root circles
    assert c.updated_at == 50.0 and c.orbit is not None and c.orbit.since == 1000.0
    c.idle()
    assert c.velocity == (0.0, 0.0) and c.update is upd


def test_without_orbit_tracking_the_vf_velocity_itself_is_flown():
    free = controller(CONFIG.flown_params()._replace(phase_locked=False))
    free.step(ROOT, [], RootView(MID, None), now=1000.0)
    untracked = controller(orbit_gain=0.0)
    untracked.step(ROOT, [], RootView(MID, None), now=1000.0)
    assert free.orbit is None and untracked.orbit is None
    command = untracked.command(telemetry(50.0), [], now=1000.0, monitoring=True)
    assert (command.east, command.north) == untracked.velocity and command.accel is None


def test_a_vf_velocity_older_than_one_and_a_half_periods_is_not_flown():
    c = controller()
    c.step(ROOT, [], RootView(MID, None), now=1000.0)
    dt = c.params.dt
    MONO[0] = 50.0 + dt
    fresh = c.command(telemetry(MONO[0]), [], now=1000.0 + dt, monitoring=True)
    assert math.hypot(fresh.east, fresh.north) > 1.0
    MONO[0] = 50.0 + 1.6 * dt
    stale = c.command(telemetry(MONO[0]), [], now=1000.0 + 1.6 * dt, monitoring=True)
    assert (stale.east, stale.north, stale.accel) == (0.0, 0.0, None)
    MONO[0] = 50.0
    joining = c.command(telemetry(50.0), [], now=1000.0, monitoring=False)
    assert (joining.east, joining.north) == (0.0, 0.0)  # not monitoring: no VF velocity
    assert c.setpoint == (0.0, 0.0)


def test_the_layer_is_held_and_the_trace_explains_the_update():
    c = controller()
    c.step(ROOT, [], RootView(MID, None), now=1000.0)
    low = c.command(telemetry(50.0, alt=5.0), [], now=1000.0, monitoring=True)
    assert low.up == CONFIG.link.max_climb_m_s  # far below its layer: the fastest climb
    trace = c.trace(1000.0, "monitoring", late_s=0.01)
    assert trace.node == 0 and trace.v_vf == c.update.velocity and trace.late_s == 0.01
    assert trace.v_setpoint == c.setpoint and trace.v_separation == c.separation


coords = st.floats(min_value=-2000.0, max_value=2000.0, allow_nan=False)
velocities = st.floats(min_value=-30.0, max_value=30.0, allow_nan=False)


@given(
    st.tuples(coords, coords), st.tuples(velocities, velocities),
    st.lists(st.tuples(coords, coords, velocities, velocities), max_size=6),
    st.floats(min_value=0.0, max_value=3.0), st.booleans(),
)  # fmt: skip
def test_no_setpoint_is_ever_faster_than_s_max(offset, vel, others, late, monitoring):
    """Wherever the drone is against its orbit (far off it: the tracking term is large),
    however fast it flies and whatever it hears, the controller asks at most S_max."""
    c = controller()
    c.step(ROOT, [], RootView(MID, (MID[0] + 500.0, MID[1])), now=1000.0)
    pos = (MID[0] + offset[0] / 10, MID[1] + offset[1] / 10)
    tel = dataclasses.replace(telemetry(MONO[0] - late, pos), velocity=Enu(vel[0], vel[1], 0.0))
    heard = [
        NodeState(id=i + 1, channel=0, role=Role.MONITOR, t=1000.0 - late, seq=1,
                  pos=(pos[0] + x / 100, pos[1] + y / 100), centre=pos, vel=(vx, vy),
                  alt_m=20.0, cohesion=1.0, battery=0.9, mode="guided")
        for i, (x, y, vx, vy) in enumerate(others)
    ]  # fmt: skip
    command = c.command(tel, heard, now=1000.0 + late, monitoring=monitoring)
    assert math.hypot(command.east, command.north) <= c.params.s_max
    assert abs(command.up) <= CONFIG.link.max_climb_m_s
