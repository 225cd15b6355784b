"""Scenario files and the fault injector (socket-free)."""

from __future__ import annotations

from pathlib import Path

import pytest
from mockharness import Harness
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.faults import (
    FaultInjector,
    GpsLoss,
    Kill,
    LinkFault,
    PacketLoss,
    ScenarioError,
    SetParam,
    Wind,
    load_scenario,
    parse_scenario,
)
from sitl_mock.modes import Behaviour, Personality
from sitl_mock.rules import RULES

SCENARIOS = Path(__file__).resolve().parents[2] / "configs" / "scenarios"


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_scenarios_are_valid(path: Path) -> None:
    names = {d.name for d in RULES[Personality.ARDUCOPTER].param_defs(1)}
    scenario = load_scenario(path, 4, names)
    assert scenario.events
    assert all(e.at >= 0 for e in scenario.events)


def test_scenario_events_parse_into_typed_faults() -> None:
    s = parse_scenario(
        {
            "events": [
                {"at": 1, "fault": "kill", "vehicles": [0]},
                {"at": 2.5, "fault": "packet_loss", "percent": 30},
                {"at": 3, "fault": "wind", "vehicles": "all", "north_m_s": 2},
                {"at": 4, "fault": "gps_loss", "vehicles": [1]},
                {"at": 5, "fault": "set_param", "name": "RTL_ALT", "value": 3000},
            ]
        },
        count=2,
    )
    kinds = [type(e) for e in s.events]
    assert kinds == [Kill, PacketLoss, Wind, GpsLoss, SetParam]
    assert s.events[1].vehicles == "all" and s.events[1].percent == 30


@pytest.mark.parametrize(
    "data,key",
    [
        ({"events": [{"at": "soon", "fault": "kill"}]}, "events[0].at"),
        ({"events": [{"at": 1, "fault": "explode"}]}, "events[0].fault"),
        ({"events": [{"at": 1, "fault": "packet_loss", "percent": 150}]}, "events[0].percent"),
        ({"events": [{"at": 1, "fault": "latency"}]}, "events[0]"),
        ({"events": [{"at": 1, "fault": "kill", "color": "red"}]}, "`color`"),
        ({"events": [{"at": 1, "fault": "kill", "vehicles": [5]}]}, "events[0].vehicles"),
        ({"events": [{"at": -1, "fault": "kill"}]}, "events[0].at"),
        ({"evnts": []}, "evnts"),
        (
            {"events": [{"at": 1, "fault": "set_param", "name": "NOPE", "value": 1}]},
            "events[0].name",
        ),
    ],
)
def test_invalid_scenarios_name_the_key(data: object, key: str) -> None:
    names = {d.name for d in RULES[Personality.PX4].param_defs(1)}
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data, count=3, source="scenario x.yaml", param_names=names)
    message = str(err.value)
    assert message.startswith("scenario x.yaml: ")
    assert key in message
    assert "\n" not in message


def test_unreadable_and_broken_files_give_one_line(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read scenario"):
        load_scenario(tmp_path / "missing.yaml", 1)
    bad = tmp_path / "bad.yaml"
    bad.write_text("events: [unclosed\n")
    with pytest.raises(ScenarioError, match="invalid YAML") as err:
        load_scenario(bad, 1)
    assert "\n" not in str(err.value)


def injector(h: Harness) -> FaultInjector:
    return FaultInjector(h.fleet, [LinkFault() for _ in range(len(h.fleet))])


def test_kill_silences_a_vehicle_and_revive_brings_it_back() -> None:
    h = Harness(Personality.PX4, count=2)
    faults = injector(h)
    faults.kill(1)
    h.advance(2.0)
    assert h.telemetry[1] == [] and len(h.telemetry[0]) > 20
    assert h.send(M.MAVLink_ping_message(1, 1, 0, 0), i=1) == []  # input dropped too
    faults.revive(1)
    h.advance(1.1)
    assert any(m.get_type() == "HEARTBEAT" for m in h.telemetry[1])


def test_battery_failure_fault_forces_a_landing() -> None:
    h = Harness(Personality.PX4)
    h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.result(M.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7)
    h.advance(5.0)
    injector(h).battery_failure(0)
    h.advance(0.2)
    assert h.ap().behaviour is Behaviour.LAND
    h.advance(1.5)
    assert h.last("BATTERY_STATUS").charge_state == M.MAV_BATTERY_CHARGE_STATE_FAILED
    assert not h.last("SYS_STATUS").onboard_control_sensors_health & (
        M.MAV_SYS_STATUS_SENSOR_BATTERY
    )


def test_gps_loss_fault_stops_px4_global_position() -> None:
    h = Harness(Personality.PX4)
    injector(h).gps_loss(0)
    h.telemetry[0].clear()
    h.advance(2.0)
    types = {m.get_type() for m in h.telemetry[0]}
    assert "GLOBAL_POSITION_INT" not in types and "GPS_RAW_INT" in types


def test_wind_fault_pushes_a_hovering_vehicle() -> None:
    h = Harness(Personality.ARDUCOPTER)
    h.result(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    h.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.result(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)
    h.advance(8.0)
    injector(h).set_wind(0, 0.0, 3.0)
    h.advance(10.0)
    assert h.ap().kin.pos[1] > 1.0  # held against the wind with a steady offset
