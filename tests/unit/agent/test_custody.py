"""The custody record on disk (swarmctl.agent.custody): believed only for the same vehicle
and the same autopilot boot, written whole or not at all, never a crash."""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, replace

from swarmctl.agent.custody import CustodyFile, default_dir
from swarmctl.agent.phases import Custody
from swarmctl.geo import Enu
from swarmctl.vehicle.types import FlightMode, LandedState, Telemetry

TEL = Telemetry(
    time_s=50.0, position=Enu(0, 0, 20), altitude_rel_m=20.0, velocity=Enu(0, 0, 0),
    heading_deg=0.0, armed=True, mode=FlightMode.HOLD, landed=LandedState.IN_AIR,
    battery_remaining=0.8, battery_voltage_v=16.0, gps_fix=3, satellites=12,
    vehicle_time_s=1000.0,  # the autopilot booted 1000 s before this snapshot
)  # fmt: skip


@dataclass
class Link:
    system_id: int = 1
    latest: Telemetry | None = TEL


def files(tmp_path, wall: float = 10_000.0, mono: float = 50.0) -> CustodyFile:
    return CustodyFile(str(tmp_path), 3, wall=lambda: wall, mono=lambda: mono)


def test_a_record_is_read_back_for_the_same_vehicle_and_boot(tmp_path):
    files(tmp_path).save(Custody.STREAMING, Link())
    record = json.loads((tmp_path / "agent-3.json").read_text())
    assert record["custody"] == "streaming" and record["sysid"] == 1
    assert record["boot_at"] == 10_000.0 - 1000.0
    # a new agent 60 s later, on a snapshot 60 s newer of the same boot
    later = Link(latest=replace(TEL, time_s=110.0, vehicle_time_s=1060.0))
    assert files(tmp_path, wall=10_060.0, mono=110.0).load(later) is Custody.STREAMING


def test_another_vehicle_or_another_boot_is_no_record(tmp_path):
    files(tmp_path).save(Custody.HELD, Link())
    assert files(tmp_path).load(Link(system_id=2)) is Custody.NONE
    rebooted = Link(latest=replace(TEL, vehicle_time_s=30.0))  # booted 970 s later
    assert files(tmp_path).load(rebooted) is Custody.NONE
    no_clock = Link(latest=replace(TEL, vehicle_time_s=math.nan))  # MAVSDK: boot unknown
    assert files(tmp_path).load(no_clock) is Custody.NONE
    files(tmp_path).save(Custody.HELD, no_clock)
    assert files(tmp_path).load(no_clock) is Custody.HELD  # the same system, boot unknown


def test_a_missing_unreadable_or_unwritable_record_is_no_record_and_no_crash(tmp_path, caplog):
    assert files(tmp_path).load(Link()) is Custody.NONE  # none yet
    (tmp_path / "agent-3.json").write_text("{not json")
    assert files(tmp_path).load(Link()) is Custody.NONE
    (tmp_path / "agent-3.json").write_text(json.dumps({"custody": "bogus", "sysid": 1}))
    assert files(tmp_path).load(Link()) is Custody.NONE
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    caplog.set_level(logging.WARNING)
    stuck = CustodyFile(str(blocked / "below"), 3)
    stuck.save(Custody.STREAMING, Link())
    stuck.save(Custody.HELD, Link())
    warned = [r for r in caplog.records if "custody not recorded" in r.getMessage()]
    assert len(warned) == 1  # once


def test_the_default_folder_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    assert default_dir() == tmp_path / "swarmctl"
    monkeypatch.delenv("XDG_STATE_HOME")
    assert default_dir().parts[-3:] == (".local", "state", "swarmctl")
