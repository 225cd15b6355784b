"""Flight EDR: hand-built recordings with known tracks and events, scored by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from swarmctl.config import load_config
from swarmctl.core.events import EventModel, EventSet
from swarmctl.gossip.messages import Flag, NodeState, Role
from swarmctl.recording.analyze import (
    analyze,
    events_for,
    flight_window,
    load_events,
    plot_flight,
    save_events,
    tracks_from,
)
from swarmctl.recording.format import Recorder, read_recording

T0 = 1000.0  # the recorder's start (wall time); everything below is s after it


def events(*rows: tuple[float, float, float, float]) -> EventSet:
    """Static events (start, period, x, y)."""
    a = np.array(rows, dtype=float).reshape(-1, 4)
    m = len(a)
    return EventSet(a[:, 0], a[:, 1], a[:, 2:4].copy(), np.zeros((m, 2)), np.zeros(m, np.int8))


class Flight:
    """Writes a recording: per drone, states at given times and positions."""

    def __init__(self, path):
        self.path = path
        self.rec = Recorder.open(
            path, fleet="test", field=(0, 0, 600, 600), sensing_range_m=30, comm_range_m=60,
            dt_s=1, started=T0,
        )  # fmt: skip
        self.rows: list[tuple[float, NodeState]] = []

    def drone(self, node, times, xy, channel=0, role=Role.MONITOR, flags=0):
        for seq, t in enumerate(times):
            x, y = xy(t) if callable(xy) else xy
            s = NodeState(
                node, channel, role, T0 + t, seq, (x, y), (x, y), (0.0, 0.0), 20.0, 1.0,
                math.nan, "guided", flags=flags,
            )  # fmt: skip
            self.rows.append((T0 + t, s))
        return self

    def read(self):
        for t, s in sorted(self.rows, key=lambda r: r[0]):  # interleaved, as heard
            self.rec.write(s, t)
        self.rec.close()
        return read_recording(self.path)


SPAN = range(61)  # states every second for 60 s


def root(f: Flight) -> Flight:
    return f.drone(0, SPAN, (100.0, 140.0), role=Role.ROOT)


def mover(f: Flight) -> Flight:
    """Drone 1 flies east along y = 100 at 5 m/s from x = 100 (its root is drone 0)."""
    return f.drone(1, SPAN, lambda t: (100.0 + 5.0 * t, 100.0))


# E0 on drone 1's path at t 20..30 (it is within 30 m from t = 24, 120 m from its root)
# E1 20 m from drone 2; E2 far from everyone; E3 starts after the flight ends.
EVENTS = events((20, 10, 250, 100), (5, 10, 500, 520), (10, 20, 300, 400), (100, 10, 500, 500))


def test_edr_and_delivered_edr_by_hand(tmp_path):
    f = mover(root(Flight(tmp_path / "f.jsonl")))
    rec = f.drone(2, SPAN, (500.0, 500.0), channel=2, role=Role.ROOT).read()  # own network
    a = analyze(rec, EVENTS)
    assert a.detected.tolist() == [True, True, False, False]
    assert a.edr == pytest.approx(2 / 3)  # E3 starts after the end: not counted
    # drone 1 saw E0 while 120 m from its root: seen, not delivered; drone 2 is its own root
    assert a.delivered.tolist() == [False, True, False, False]
    assert a.delivered_edr == pytest.approx(1 / 3)
    assert a.counts == {
        "events": 4, "counted": 3, "detected": 2, "delivered": 1, "states": 3 * 61,
        "samples": 61, "skipped_lines": 0,
    }  # fmt: skip
    assert (a.duration, a.t_end, a.drones) == (60.0, 60.0, [0, 1, 2])
    d = json.loads(json.dumps(a.to_dict()))
    assert d["edr"] == pytest.approx(2 / 3) and d["drones"] == [0, 1, 2]
    assert [e["delivered"] for e in d["events"]] == [False, True, False, False]


def test_delivered_when_connected_to_the_root(tmp_path):
    f = mover(root(Flight(tmp_path / "f.jsonl")))
    f.drone(3, SPAN, (250.0, 140.0))  # 150 m from the root: reached only through a chain
    f.drone(4, SPAN, (160.0, 140.0))  # 60 m from the root (exactly R_comm still hears)
    f.drone(5, SPAN, (205.0, 140.0))  # 45 m from 4 and from 3: hops 0 - 4 - 5 - 3
    a = analyze(f.read(), EVENTS)
    tr = a.tracks
    col = {int(n): i for i, n in enumerate(tr.ids)}
    assert tr.connected[:, col[3]].all() and tr.connected[:, col[0]].all()
    k = 24  # drone 1 at (220, 100): 46 m from drone 5, in range of the chain
    assert tr.times[k] == 24.0 and tr.connected[k, col[1]]
    assert a.delivered[0] and a.counts["delivered"] == 1


def test_other_channels_do_not_relay_and_no_root_means_not_connected(tmp_path):
    f = root(Flight(tmp_path / "f.jsonl"))
    f.drone(1, SPAN, (150.0, 140.0))  # 50 m from the root: connected
    f.drone(2, SPAN, (200.0, 140.0), channel=7)  # in range, other channel: relays nothing
    f.drone(3, SPAN, (250.0, 140.0))  # channel 0, reachable only through drone 2
    f.drone(4, SPAN, (400.0, 400.0), channel=9)  # a channel without a root
    tr = tracks_from(f.read())
    assert tr.connected.all(axis=0).tolist() == [True, True, False, False, False]
    assert (tr.channel[:, 2] == 7).all()


def test_on_ground_drones_do_not_detect(tmp_path):
    f = mover(root(Flight(tmp_path / "f.jsonl")))
    landed = Flag.ON_GROUND | Flag.HOLDING
    rec = f.drone(2, SPAN, (500.0, 500.0), channel=2, role=Role.ROOT, flags=landed).read()
    a = analyze(rec, EVENTS)
    assert a.detected.tolist() == [True, False, False, False]
    assert a.edr == pytest.approx(1 / 3)
    assert np.isnan(a.tracks.pos[:, 2]).all()


def test_stale_states_make_the_drone_absent(tmp_path):
    f = mover(root(Flight(tmp_path / "f.jsonl")))
    quiet = [0, 1, *range(20, 61)]  # silent from 1 s to 20 s: E1 (5..15 s) passes unseen
    a = analyze(f.drone(2, quiet, (500.0, 500.0), channel=2, role=Role.ROOT).read(), EVENTS)
    pos = a.tracks.pos[:, 2, 0]
    assert np.isfinite(pos[[0, 1, 2, 3, 4, 20]]).all()  # 3 s old still counts
    assert np.isnan(pos[5:20]).all()
    assert a.detected.tolist() == [True, False, False, False]


def test_absent_before_the_first_state_and_grid_from_first_to_last(tmp_path):
    f = root(Flight(tmp_path / "f.jsonl"))
    f.drone(1, range(10, 31), (120.0, 140.0))
    f.drone(2, [4.5, 5.2, 5.9], (130.0, 140.0))  # several states per step: the last counts
    tr = tracks_from(f.read(), dt=0.5)
    assert tr.t0 == T0 and tr.times[0] == 0.0 and tr.times[-1] == 60.0 and tr.times.size == 121
    assert np.isnan(tr.pos[:20, 1]).all() and np.isfinite(tr.pos[20:61, 1]).all()
    assert np.isnan(tr.pos[67:, 1]).all()  # stale from 33.5 s
    assert np.isfinite(tr.pos[12, 2]).all() and np.isnan(tr.pos[8, 2]).all()


def test_t0_shifts_event_times(tmp_path):
    f = mover(root(Flight(tmp_path / "f.jsonl")))
    rec = f.drone(2, SPAN, (500.0, 500.0), channel=2, role=Role.ROOT).read()
    late = analyze(rec, EVENTS, t0=T0 + 30)  # E0 now at flight time 50..60, drone 1 is gone
    assert late.tracks.times[0] == -30.0
    assert late.detected.tolist() == [False, True, False, False]


def test_no_states_is_an_error(tmp_path):
    rec = Flight(tmp_path / "f.jsonl").read()
    with pytest.raises(ValueError, match="no drone states"):
        analyze(rec, EVENTS)


def test_events_file_round_trip(tmp_path):
    ev = EventSet(
        np.array([1.5, 20.0]), np.array([5.0, 30.0]), np.array([[1.0, 2.0], [3.0, 4.0]]),
        np.array([[0.0, 0.0], [2.5, -1.0]]), np.array([0, 2], np.int8),
    )  # fmt: skip
    path = save_events(tmp_path / "events.json", ev, t0=T0)
    back, t0 = load_events(path)
    assert t0 == T0
    for a, b in zip(ev, back, strict=True):
        np.testing.assert_array_equal(a, b)
    bare = tmp_path / "bare.json"
    bare.write_text('[{"start": 3, "period": 10, "x": 5, "y": 6}]')
    back, t0 = load_events(bare)
    assert t0 is None and back.origin.tolist() == [[5.0, 6.0]] and back.velocity.shape == (1, 2)
    bad = tmp_path / "bad.json"
    bad.write_text('{"events": [{"start": 1}]}')
    with pytest.raises(ValueError, match="not an events file") as err:
        load_events(bad)
    assert "\n" not in str(err.value)


def test_events_for_is_deterministic_per_seed():
    cfg = load_config("configs/live.yaml")
    a = events_for(cfg, EventModel.MOBILE, 3, 0.0, 120.0)
    b = events_for(cfg, EventModel.MOBILE, 3, 0.0, 120.0)
    c = events_for(cfg, EventModel.MOBILE, 4, 0.0, 120.0)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.start, c.start)
    assert a.start.size == cfg.events.count and (a.start < 120.0).all()
    assert (a.origin <= 600).all() and np.abs(a.velocity).max() > 0
    shifted = events_for(cfg, EventModel.MOBILE, 3, 12.0, 120.0)
    np.testing.assert_allclose(shifted.start, a.start + 12.0)
    with pytest.raises(ValueError, match="wall time"):
        events_for(cfg, EventModel.STATIC, 3, T0 * 1e6, 120.0)


def test_events_for_the_flight_window(tmp_path):
    f = root(Flight(tmp_path / "f.jsonl"))
    rec = f.drone(1, range(5, 50), (120.0, 140.0)).read()
    start, duration = flight_window(rec)
    assert (start, duration) == (0.0, 60.0)
    cfg = load_config("configs/live.yaml")
    a = analyze(rec, events_for(cfg, EventModel.STATIC, 0, start, duration))
    assert a.counts["counted"] == cfg.events.count and 0 < a.edr < 1


def test_events_lie_in_the_recorded_field_and_the_flight_is_checked_against_it(tmp_path):
    """A recording's own field (its header) places the events, wherever it lies; drones
    flying outside it are reported (a flight scored 0.0 for having flown elsewhere)."""
    cfg = load_config("configs/live.yaml")
    field = (1000.0, -200.0, 1300.0, 100.0)
    ev = events_for(cfg, EventModel.STATIC, 0, 0.0, 60.0, field=field)
    assert (ev.origin[:, 0] >= 1000).all() and (ev.origin[:, 0] <= 1300).all()
    assert (ev.origin[:, 1] >= -200).all() and (ev.origin[:, 1] <= 100).all()
    base = events_for(cfg, EventModel.STATIC, 0, 0.0, 60.0)  # the same draws, scaled
    np.testing.assert_allclose(ev.origin - (1000.0, -200.0), base.origin * 300.0 / 600.0)
    inside = analyze(mover(root(Flight(tmp_path / "in.jsonl"))).read(), EVENTS)
    assert inside.in_field == 1.0
    far = Flight(tmp_path / "far.jsonl").drone(0, SPAN, (9e6, 9e6), role=Role.ROOT)
    outside = analyze(far.drone(1, SPAN, (50.0, 50.0)).read(), EVENTS)
    assert outside.in_field == pytest.approx(0.5) and outside.to_dict()["in_field"] == 0.5


def test_plot_writes_a_png(tmp_path):
    f = mover(root(Flight(tmp_path / "f.jsonl")))
    a = analyze(f.read(), EVENTS)
    out = plot_flight(a, tmp_path / "flight.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
