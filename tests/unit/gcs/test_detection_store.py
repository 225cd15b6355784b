"""The ground station's detections file (swarmctl.gcs.detections.DetectionStore), a real
SQLite file: each (drone, seq) once, whoever stores it, placed on the map."""

from __future__ import annotations

import pymap3d
import pytest

from swarmctl.gcs.detections import DetectionStore, StoreError, Taken
from swarmctl.geo import GeoOrigin
from swarmctl.gossip.messages import Detection

ORIGIN = GeoOrigin(47.395, 8.542, 488.0)


def report(
    node: int, seq: int, east: float = 120.0, north: float = 80.0, epoch: int = 9
) -> Detection:
    return Detection(node=node, t=50.0 + seq, pos=(100.0, 60.0), target=(east, north),
                     kind="fire", seq=seq, confidence=0.7, sigma_m=4.0, epoch=epoch)  # fmt: skip


def test_each_report_once_and_where_it_is_on_the_map(tmp_path):
    store = DetectionStore(tmp_path / "d.sqlite", ORIGIN)
    assert store.take(report(3, 1), received=1.0) is Taken.NEW
    assert store.take(report(3, 1), received=2.0) is Taken.REPEAT  # a resend: not again
    assert store.take(report(4, 1), received=3.0) is Taken.NEW  # another drone's first
    # another report under a stored id (a forger ahead of the drone): not taken
    assert store.take(report(3, 1, east=999.0), received=4.0) is Taken.CONFLICT
    # the same drone with a new disk counts from 1 again: a new epoch, a new report
    assert store.take(report(3, 1, epoch=10), received=5.0) is Taken.NEW
    assert len(store) == 3
    (_, first), (_, second), _ = list(store.reports())
    assert (first.node, first.seq, first.east_m, first.received) == (3, 1, 120.0, 1.0)
    lat, lon, _ = pymap3d.enu2geodetic(120.0, 80.0, 0.0, *ORIGIN)
    assert (first.lat, first.lon) == pytest.approx((lat, lon), abs=1e-9)
    assert (first.drone_east_m, first.sigma_m, second.node) == (100.0, 4.0, 4)


def test_two_desks_on_one_file_count_nothing_twice(tmp_path):
    a = DetectionStore(tmp_path / "d.sqlite", ORIGIN)
    b = DetectionStore(tmp_path / "d.sqlite", ORIGIN)
    taken = [a.take(report(1, s), 1.0) for s in (1, 2)]
    taken += [b.take(report(1, s), 2.0) for s in (2, 3)]
    assert [t.value for t in taken] == ["new", "new", "repeat", "new"]
    assert len(a) == len(b) == 3


def test_since_and_after_a_row(tmp_path):
    store = DetectionStore(tmp_path / "d.sqlite", ORIGIN)
    for seq in (1, 2, 3):
        store.take(report(0, seq), received=float(seq * 10))
    assert [r.seq for _, r in store.reports(since=20.0)] == [2, 3]
    rowid = next(iter(store.reports()))[0]
    assert [r.seq for _, r in store.reports(after_rowid=rowid)] == [2, 3]


def test_a_file_that_cannot_be_opened_is_a_clear_error(tmp_path):
    (tmp_path / "taken").write_text("a file where the folder should be")
    with pytest.raises(StoreError, match=r"detections file .*taken/d\.sqlite"):
        DetectionStore(tmp_path / "taken" / "d.sqlite", ORIGIN)
