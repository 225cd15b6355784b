"""The map's frames (swarmctl.gcs.web.frames) and a recording played back (sources)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from swarmctl.gcs.observe import format_view, observe
from swarmctl.gcs.web.frames import FrameSettings, build_frame, links
from swarmctl.gcs.web.sources import Playback, ReplaySource
from swarmctl.gossip.messages import (
    Ack,
    Action,
    Command,
    Detection,
    Flag,
    NodeState,
    Role,
    RootBeacon,
)
from swarmctl.recording.format import Recorder, read_recording


def components(n: int, pairs) -> int:
    a, b = zip(*pairs, strict=True)
    return connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)))[0]


SETTINGS = FrameSettings(comm_range_m=60.0, stale_after_s=1.0, lost_after_s=3.0)


def state(i: int, t: float, pos, channel: int = 0, role=Role.MONITOR, flags: int = 0):
    return NodeState(
        i, channel, role, t, int(t), pos, pos, (1.0, 0.0), 10.0, 0.5, math.nan, "guided",
        flags=flags, phase="monitoring",
    )  # fmt: skip


def test_links_are_the_pairs_within_comm_range():
    pts = [[0, 0], [50, 0], [100, 0], [0, 61]]
    pairs, count = links(np.array(pts, dtype=float), 60.0)
    assert sorted(zip(pairs[::2], pairs[1::2], strict=True)) == [(0, 1), (1, 2)] and count == 2


def test_a_dense_swarm_draws_a_thinned_set_of_links_that_joins_what_the_links_join():
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.uniform(0, 150, (300, 2)), rng.uniform(400, 500, (100, 2))])
    pairs, count = links(pts, 60.0)
    every = cKDTree(pts).query_pairs(60.0)
    shown = set(zip(pairs[::2], pairs[1::2], strict=True))
    assert count == len(every) > 4 * len(pts) and len(shown) <= 3 * len(pts)
    assert shown <= every  # only real links
    assert components(len(pts), shown) == components(len(pts), every) == 2  # gap kept
    nearest = cKDTree(pts).query(pts, k=2)[1][:, 1]
    assert all((min(i, j), max(i, j)) in shown for i, j in enumerate(nearest))


def test_a_frame_marks_stale_and_lost_drones_and_leaves_lost_ones_out_of_networks():
    states = [
        state(0, 100.0, (0.0, 0.0), role=Role.ROOT),
        state(1, 99.5, (50.0, 0.0)),  # fresh
        state(2, 98.0, (100.0, 0.0)),  # 2 s silent: stale
        state(3, 96.0, (150.0, 0.0)),  # 4 s silent: lost
        state(4, 100.0, (0.0, 50.0)),  # fresh, but its session ended (token gone)
        state(5, 100.0, (9.0, 9.0), flags=int(Flag.ON_GROUND)),  # on the ground: no link
    ]
    f = build_frame(states, 100.0, SETTINGS, alive=frozenset({0, 1, 2, 3, 5}))
    status = {d["id"]: d["status"] for d in f["drones"]}
    assert status == {0: "ok", 1: "ok", 2: "stale", 3: "lost", 4: "lost", 5: "ok"}
    (net,) = f["networks"]
    assert net["root"] == 0 and net["size"] == 3 and net["connected"] is True  # 0, 1, 2
    ids = [d["id"] for d in f["drones"]]
    pairs = zip(f["links"][::2], f["links"][1::2], strict=True)
    drawn = {tuple(sorted((ids[a], ids[b]))) for a, b in pairs}
    assert drawn == {(0, 1), (1, 2)}  # neither the lost drones nor the landed one
    by_id = {d["id"]: d for d in f["drones"]}
    assert by_id[5]["flags"] == ["ON_GROUND"] and by_id[5]["net"] is False
    assert by_id[1]["batt"] is None  # NaN battery: JSON null
    assert by_id[2]["age"] == 2.0


def test_a_network_with_a_gap_is_shown_not_connected_with_its_relocation_target():
    states = [state(0, 10.0, (0.0, 0.0), role=Role.ROOT), state(1, 10.0, (200.0, 0.0))]
    beacon = RootBeacon(0, 0, 10.0, 3, (0.0, 0.0), (300.0, 40.0), 2)
    f = build_frame(states, 10.0, SETTINGS, beacons=[beacon])
    (net,) = f["networks"]
    assert net["connected"] is False and net["target"] == [300.0, 40.0]
    assert f["links"] == []


def _recording(tmp_path, gap_after: float = math.inf):
    """Three drones flying east at 1 m/s for 20 s from x = 100, 200, 300; drone 2 falls
    silent after ``gap_after``; one detection at 12 s; a command and its Ack at 5 s."""
    path = tmp_path / "r.jsonl"
    with Recorder.open(
        path, fleet="t", field=(0, 0, 600, 600), sensing_range_m=30, comm_range_m=60,
        dt_s=1.0, started=1000.0,
    ) as rec:  # fmt: skip
        for k in range(21):
            t = 1000.0 + k
            for i in range(3):
                if i == 2 and k > gap_after:
                    continue
                role = Role.ROOT if i == 0 else Role.MONITOR
                rec.write(state(i, t, (100.0 * (i + 1) + k, 50.0), role=role), t + 0.01)
            if k == 12:
                rec.write(Detection(1, t, (212.0, 50.0), (220.0, 60.0)), t + 0.02)
            if k == 5:
                rec.write(Command("c1", 0, Action.HOLD, t), t)
                rec.write(Ack("c1", 0, False, "not flying"), t + 0.1)
    return read_recording(path)


def test_a_replay_shows_each_drone_where_it_was_at_that_time(tmp_path):
    source = ReplaySource(_recording(tmp_path), SETTINGS)
    assert source.start == 1000.01 and source.duration == pytest.approx(20.0)  # first, last line
    f = source.frame_at(1010.5)
    assert [(d["id"], d["x"]) for d in f["drones"]] == [(0, 110.0), (1, 210.0), (2, 310.0)]
    assert f["t"] == pytest.approx(10.49)  # since the first line
    assert f["detections"] == []
    assert [line["text"] for line in f["log"]] == ["-> 0: hold", "<- 0: refused (not flying)"]
    later = source.frame_at(1012.5)
    assert [(d["node"], d["x"], d["y"]) for d in later["detections"]] == [(1, 220.0, 60.0)]
    before = source.frame_at(999.0)
    assert before["drones"] == []  # nothing heard yet


def test_a_drone_silent_in_the_recording_turns_stale_then_lost(tmp_path):
    source = ReplaySource(_recording(tmp_path, gap_after=8), SETTINGS)
    status = lambda t: {d["id"]: d["status"] for d in source.frame_at(t)["drones"]}[2]  # noqa: E731
    assert status(1008.5) == "ok"
    assert status(1010.5) == "stale"
    assert status(1012.5) == "lost"
    lost = {d["id"]: d for d in source.frame_at(1015.0)["drones"]}[2]
    assert lost["x"] == 308.0  # where it was last heard
    assert source.frame_at(1015.0)["networks"][0]["size"] == 2


def test_an_empty_recording_cannot_be_replayed(tmp_path):
    path = tmp_path / "empty.jsonl"
    Recorder.open(path, fleet="t", field=(0, 0, 1, 1), sensing_range_m=1, comm_range_m=1,
                  dt_s=1.0).close()  # fmt: skip
    with pytest.raises(ValueError, match="no drone state"):
        ReplaySource(read_recording(path), SETTINGS)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_playback_plays_pauses_seeks_and_changes_speed():
    clock = Clock()
    p = Playback(100.0, clock)
    clock.t = 10.0
    assert p.position == 10.0
    p.set_speed(4.0)
    clock.t = 12.0
    assert p.position == 18.0
    p.pause()
    clock.t = 50.0
    assert p.position == 18.0 and not p.playing
    p.seek(70.0)
    assert p.position == 70.0
    p.play()
    clock.t = 60.0
    assert p.position == 100.0 and not p.playing  # it stops at the end
    p.play()  # from the start again
    assert p.position == 0.0 and p.playing
    p.seek(-5.0)
    assert p.position == 0.0
    p.seek(1e9)
    assert p.position == 100.0
    for bad in (0.0, 1000.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="speed"):
            p.set_speed(bad)


def test_whose_a_hands_off_drone_is_shows_in_the_frame_and_in_gcs_status():
    """A drone its agent let go (phase autopilot_failsafe) carries why: the map's frame and
    the ``gcs status`` text both say it; a drone the agent flies says nothing."""
    taken = msgspec.structs.replace(
        state(1, 100.0, (50.0, 0.0), flags=int(Flag.LEAVING)),
        phase="autopilot_failsafe", why="Geofence violated", mode="hold",
    )  # fmt: skip
    states = [state(0, 100.0, (0.0, 0.0), role=Role.ROOT), taken]
    frame = build_frame(states, 100.0, SETTINGS)
    assert [d["why"] for d in frame["drones"]] == ["", "Geofence violated"]
    text = format_view(observe(states, 100.0, 60.0)).splitlines()
    assert text[-1].split()[3] == "autopilot_failsafe" and text[-1].endswith("(Geofence violated)")
    assert "(" not in text[-2]
