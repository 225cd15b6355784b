"""The agent's detections waiting for a ground station (swarmctl.agent.outbox), in a real
SQLite file: kept across a restart, sent again with a back-off, bounded, never a seq
used twice."""

from __future__ import annotations

import pytest

from swarmctl.agent.outbox import Outbox, OutboxError
from swarmctl.gossip.messages import Detection


def sighting(confidence: float = 0.9, t: float = 100.0) -> Detection:
    return Detection(node=0, t=t, pos=(1.0, 2.0), target=(30.0, 40.0), kind="fire",
                     confidence=confidence, sigma_m=3.0)  # fmt: skip


def test_kept_across_a_restart_and_seqs_never_reused(tmp_path):
    path = tmp_path / "q.sqlite"
    box = Outbox(path, node=7, capacity=100)
    a, b = box.add(sighting(), now=0.0), box.add(sighting(), now=0.0)
    assert (a.node, a.seq, b.seq) == (7, 1, 2) and a.target == (30.0, 40.0)
    assert a.epoch == b.epoch == box.epoch > 0
    box.due(0.0)  # sent: the next try is a second later
    box.close()
    again = Outbox(path, node=7, capacity=100)  # the agent restarted
    assert [d.seq for d in again] == [1, 2] and next(iter(again)) == a
    assert again.epoch == box.epoch and len(again) == 2
    assert [d.seq for d in again.due(-1e9)] == [1, 2]  # at once, whatever the clock says
    assert again.acknowledged([1, 2, 99]) == 2 and len(again) == 0
    assert again.add(sighting(), now=0.0).seq == 3  # an empty queue still remembers
    again.close()
    (tmp_path / "new").mkdir()
    other = Outbox(tmp_path / "new" / "q.sqlite", node=7, capacity=100)  # a new disk
    assert other.add(sighting(), now=0.0).seq == 1 and other.epoch != box.epoch
    other.close()


def test_sent_again_with_a_back_off_until_acknowledged(tmp_path):
    box = Outbox(tmp_path / "q.sqlite", node=0, capacity=100)
    box.add(sighting(), now=0.0)
    sends = [t for t in (x * 0.5 for x in range(0, 80)) if box.due(t)]
    assert sends == [0.0, 1.0, 3.0, 7.0, 15.0, 25.0, 35.0]  # 1, 2, 4, 8 s, then every 10 s
    box.retry_now(36.0)  # the ground station is heard again
    assert [d.seq for d in box.due(36.0)] == [1]
    box.acknowledged([1])
    assert box.due(1000.0) == []


def test_when_full_the_lowest_confidence_oldest_go_first_and_are_counted(tmp_path):
    box = Outbox(tmp_path / "q.sqlite", node=0, capacity=3)
    for c in (0.9, 0.2, 0.5, 0.2):
        box.add(sighting(confidence=c), now=0.0)
    assert [(d.seq, d.confidence) for d in box] == [(1, 0.9), (3, 0.5), (4, 0.2)]
    box.add(sighting(confidence=0.95), now=0.0)
    assert [d.seq for d in box] == [1, 3, 5] and box.dropped == 2


def test_a_folder_that_cannot_be_made_is_a_clear_error(tmp_path):
    (tmp_path / "taken").write_text("a file where the folder should be")
    with pytest.raises(OutboxError, match=r"detection queue .*taken/q\.sqlite"):
        Outbox(tmp_path / "taken" / "q.sqlite", node=0, capacity=3)
