"""The agent's detections not yet acknowledged by a ground station, on disk (SQLite).

A detection stays here until a ground station says it has stored it: through a partition,
a router outage or an agent restart nothing is lost, only late. Each is sent again with
a back-off. The queue is bounded: when full, the lowest-confidence oldest go first, and
are counted, never silently. Its sequence numbers never repeat for one node (the last one
is kept even when the queue is empty), so the ground station can take each (node, seq)
once.
"""

from __future__ import annotations

import secrets
import sqlite3
from collections.abc import Iterator
from pathlib import Path

from swarmctl.gossip.messages import Detection, decode, encode

_SCHEMA = """
CREATE TABLE IF NOT EXISTS pending (
    seq INTEGER PRIMARY KEY,
    confidence REAL NOT NULL,
    body BLOB NOT NULL,          -- the Detection, msgpack as on the wire
    tries INTEGER NOT NULL DEFAULT 0,
    due REAL NOT NULL            -- the fleet clock of the next send
);
CREATE INDEX IF NOT EXISTS pending_evict ON pending (confidence, seq);
CREATE INDEX IF NOT EXISTS pending_due ON pending (due, seq);
CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
"""
FIRST_RETRY_S = 1.0
MAX_RETRY_S = 10.0  # a ground station heard again gets what waits within this


class OutboxError(OSError):
    """The queue's file cannot be opened or written (say where, and why)."""


class Outbox:
    def __init__(self, path: Path | str, node: int, capacity: int) -> None:
        self.path, self.node, self.capacity = Path(path), node, capacity
        self.dropped = 0  # evicted, queue full (since this agent started)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, isolation_level=None)
            self._db.executescript(_SCHEMA)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")  # a power cut may lose the last
            self.epoch = self._epoch()
            self._count = self._db.execute("SELECT COUNT(*) FROM pending").fetchone()[0]
            self.retry_now(-1e300)  # a restart sends what waits at once, whatever the clock says
        except (sqlite3.Error, OSError) as err:
            raise OutboxError(f"detection queue {self.path}: {err}") from None

    def close(self) -> None:
        self._db.close()

    def _epoch(self) -> int:
        """This queue file's random id: a drone whose disk was replaced counts its seqs
        from 1 again, and (node, epoch, seq) still names each detection once."""
        row = self._db.execute("SELECT value FROM meta WHERE name = 'epoch'").fetchone()
        if row:
            return int(row[0])
        epoch = secrets.randbelow(2**31 - 1) + 1
        self._db.execute("INSERT INTO meta VALUES ('epoch', ?)", (epoch,))
        return epoch

    def _next_seq(self) -> int:
        row = self._db.execute("SELECT value FROM meta WHERE name = 'seq'").fetchone()
        seq = (row[0] if row else 0) + 1
        self._db.execute("INSERT OR REPLACE INTO meta VALUES ('seq', ?)", (seq,))
        return seq

    def add(self, detection: Detection, now: float) -> Detection:
        """Keep ``detection`` (its node and seq set here) until acknowledged; due now."""
        with self._db:
            self._db.execute("BEGIN IMMEDIATE")
            seq = self._next_seq()
            kept = Detection(
                node=self.node, t=detection.t, pos=detection.pos, target=detection.target,
                kind=detection.kind, seq=seq, confidence=detection.confidence,
                sigma_m=detection.sigma_m, epoch=self.epoch,
            )  # fmt: skip
            self._db.execute(
                "INSERT INTO pending (seq, confidence, body, due) VALUES (?, ?, ?, ?)",
                (seq, kept.confidence, encode(kept), now),
            )
            self._count += 1
            over = self._count - self.capacity
            if over > 0:
                self._db.execute(
                    "DELETE FROM pending WHERE seq IN (SELECT seq FROM pending"
                    " ORDER BY confidence, seq LIMIT ?)", (over,),
                )  # fmt: skip
                self.dropped += over
                self._count -= over
        return kept

    def due(self, now: float, limit: int = 64) -> list[Detection]:
        """The detections to send now (the oldest first), each given its next back-off."""
        rows = self._db.execute(
            "SELECT seq, body, tries FROM pending WHERE due <= ? ORDER BY seq LIMIT ?",
            (now, limit),
        ).fetchall()
        with self._db:
            for seq, _, tries in rows:
                wait = min(MAX_RETRY_S, FIRST_RETRY_S * 2 ** min(tries, 8))
                self._db.execute(
                    "UPDATE pending SET tries = tries + 1, due = ? WHERE seq = ?", (now + wait, seq)
                )
        return [d for _, body, _ in rows if isinstance(d := decode(body), Detection)]

    def acknowledged(self, seqs: list[int]) -> int:
        """Forget these (a ground station stored them); how many were still here."""
        with self._db:
            before = self._db.total_changes
            self._db.executemany("DELETE FROM pending WHERE seq = ?", [(s,) for s in seqs])
            gone = self._db.total_changes - before
        self._count -= gone
        return gone

    def retry_now(self, now: float) -> None:
        """The ground station is heard again: send what waits at once, back-off reset."""
        with self._db:
            self._db.execute("UPDATE pending SET tries = 0, due = ?", (now,))

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[Detection]:
        for (body,) in self._db.execute("SELECT body FROM pending ORDER BY seq"):
            if isinstance(d := decode(body), Detection):
                yield d
