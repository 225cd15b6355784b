"""simulate --record: a simulator run as a flight recording, the same run ``simulate`` scores."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from swarmctl.cli import cli
from swarmctl.config import load_config
from swarmctl.core.events import EventModel
from swarmctl.gossip.messages import Detection, NodeState, Role, RootBeacon
from swarmctl.recording.format import Recorder, header_for, read_recording
from swarmctl.sim.record import _write_period, record_run
from swarmctl.sim.runner import Simulation, simulate

from ...conftest import PAPER_YAML

N, DURATION, SEED = 6, 40, 3
SMALL = {"uav.count": N, "sim.duration_s": DURATION}
CLI_SMALL = ["--config", str(PAPER_YAML), "--set", f"uav.count={N}",
             "--set", f"sim.duration_s={DURATION}"]  # fmt: skip


@pytest.fixture(scope="module")
def config():
    return load_config(PAPER_YAML).with_overrides(SMALL)


@pytest.fixture(scope="module")
def recorded(config, tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.jsonl"
    return record_run(config, "vf", EventModel.MOBILE, SEED, path, PAPER_YAML)


def lines_of(recorded, kind):
    return [(t, m) for t, m in read_recording(recorded.path).lines if isinstance(m, kind)]


def test_the_file_reads_back_whole_with_the_header_a_map_needs(recorded):
    rec = read_recording(recorded.path)
    assert rec.skipped == 0 and rec.counts() == recorded.counts
    h = rec.header
    assert (h.version, h.started, h.config) == (1, 0.0, str(PAPER_YAML))
    assert h.field == (0.0, 0.0, 1500.0, 1500.0)
    assert (h.sensing_range_m, h.comm_range_m, h.dt_s, h.circle_radius_m) == (
        100.0, 200.0, 1.0, 40.0,
    )  # fmt: skip
    times = [t for t, _ in rec.lines]
    assert times == sorted(times) and times[0] == 0.0 and times[-1] == DURATION


def test_one_state_per_drone_per_period_at_the_simulators_positions(config, recorded):
    sim = Simulation(config, "vf", [SEED])  # run again, apart: the same seed, the same run
    sim.run()
    tracks, dt = sim.tracks[:, 0], config.sim.dt_s
    states = lines_of(recorded, NodeState)
    assert len(states) == N * (sim.n_steps + 1)
    for t, s in states:
        k = s.seq
        assert t == s.t == k * dt
        assert s.pos == tuple(tracks[k, s.id])  # exactly, as plain floats
        assert all(type(v) is float for v in (*s.pos, *s.centre, *s.vel))
        want_vel = (tracks[k, s.id] - tracks[k - 1, s.id]) / dt if k else (0.0, 0.0)
        assert s.vel == tuple(want_vel)
        assert s.role is (Role.ROOT if s.id == 0 else Role.MONITOR) and s.channel == 0
        assert (s.mode, s.phase, s.flags, s.alt_m) == ("sim", "monitoring", 0, 0.0)
        assert math.isnan(s.battery)
    per_period = {}
    for _, s in states:
        per_period.setdefault(s.seq, []).append(s.id)
    assert all(sorted(ids) == list(range(N)) for ids in per_period.values())
    beacons = lines_of(recorded, RootBeacon)
    assert [b.seq for _, b in beacons] == list(range(sim.n_steps + 1))
    assert all((b.root, b.channel, b.target, b.epoch) == (0, 0, None, 0) for _, b in beacons)


def test_detections_are_the_events_simulate_counts_as_detected(config, recorded):
    out = simulate(config, "vf", EventModel.MOBILE, [SEED])
    ev, detected = out.events[0], out.detected[0]
    assert 0 < detected.sum() < detected.size  # the case says something
    assert recorded.outcome.result.edr == out.result.edr
    tracks, times, r_s = out.sim.tracks[:, 0], out.sim.times, config.uav.sensing_range_m
    seen = []
    for t, d in lines_of(recorded, Detection):
        age = t - ev.start
        where = ev.origin + ev.velocity * age[:, None]
        (e,) = np.flatnonzero((age >= 0) & (age <= ev.period) & (where == d.target).all(1))
        seen.append(int(e))
        k = int(np.flatnonzero(times == t)[0])
        assert d.pos == tuple(tracks[k, d.node])
        assert math.dist(d.pos, d.target) <= r_s
        for j in np.flatnonzero((times >= ev.start[e]) & (times < t)):  # none saw it before
            at = ev.origin[e] + ev.velocity[e] * (times[j] - ev.start[e])
            assert np.hypot(*(tracks[j] - at).T).min() > r_s
    assert len(seen) == len(set(seen))
    assert set(seen) == set(np.flatnonzero(detected).tolist())


def test_a_relocating_root_announces_its_target(config, tmp_path):
    sim = Simulation(config, "vf", [SEED])
    sim.swarm.relocate(0, 0, (400.0, 500.0))
    path = tmp_path / "one.jsonl"
    with Recorder.open_with(path, header_for(config, None, started=0.0)) as rec:
        _write_period(rec, sim.swarm, 0, 0.0, np.zeros_like(sim.swarm.pos))
    (beacon,) = [m for _, m in read_recording(path).lines if isinstance(m, RootBeacon)]
    assert beacon.target == (400.0, 500.0)


def test_the_cli_records_the_first_seed_and_reports_the_batch_unchanged(tmp_path):
    path = tmp_path / "deep" / "run.jsonl"
    args = ["simulate", *CLI_SMALL, "--seeds", "2", "--json"]
    plain = CliRunner().invoke(cli, args)
    result = CliRunner().invoke(cli, [*args, "--record", str(path)])
    assert plain.exit_code == 0 and result.exit_code == 0, result.output
    got, want = json.loads(result.stdout), json.loads(plain.stdout)  # one object each
    assert got["edr"] == want["edr"] and got["seeds"] == [0, 1]
    assert got["connected_fraction"] == want["connected_fraction"]
    assert result.stderr.strip() == f"recording: {path}"
    assert read_recording(path).skipped == 0
    states = [m for _, m in read_recording(path).lines if isinstance(m, NodeState)]
    assert len(states) == N * (DURATION + 1)


@pytest.mark.parametrize(
    ("content", "name", "needle"),
    [
        ("a flight\n", "run.jsonl", "already exists and is not empty; not overwriting"),
        (None, "run.csv", "expected a .jsonl file name"),
    ],
)
def test_the_cli_refuses_a_recording_it_cannot_write_before_running(
    tmp_path, monkeypatch, content, name, needle
):
    def never(*args, **kwargs):
        raise AssertionError("the run started")

    monkeypatch.setattr("swarmctl.sim.record.simulate", never)
    monkeypatch.setattr("swarmctl.sim.record.simulate_recorded", never)
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    result = CliRunner().invoke(cli, ["simulate", *CLI_SMALL, "--record", str(path)])
    assert result.exit_code == 2, result.output
    assert result.output.strip() == f"Error: --record {path}: {needle}"
    assert (path.read_text() if content is not None else path.exists()) == (content or False)


def test_analyze_scores_a_simulator_recording_as_simulate_does(config, recorded):
    args = ["analyze", str(recorded.path), "--events-model", "mobile", "--seed", str(SEED)]
    result = CliRunner().invoke(cli, [*args, "--config", str(PAPER_YAML), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["edr"] == recorded.outcome.result.edr[0]
    assert out["drones"] == N and out["duration_s"] == DURATION
    assert out["counts"]["skipped_lines"] == 0
