"""The ground station's detections: every report the drones send, stored once (SQLite)
and acknowledged, so a drone forgets only what is safely on the ground.

``DetectionStore`` is the file (docs/detections.md has its schema); ``DetectionDesk``
hears the fleet, stores each (node, seq) once and acknowledges what it stored (again when
a report comes again: the first acknowledgement may have been lost). Several desks may
share one file: the primary key takes each report once whoever hears it first.
"""

from __future__ import annotations

import asyncio
import enum
import json
import logging
import sqlite3
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

from swarmctl.geo import GeoOrigin, enu_to_geodetic
from swarmctl.gossip.messages import Detection, DetectionAck
from swarmctl.gossip.node import GossipNode

_log = logging.getLogger(__name__)
_SCHEMA = """
CREATE TABLE IF NOT EXISTS reports (
    node INTEGER NOT NULL,        -- the drone
    epoch INTEGER NOT NULL,       -- its queue's random id (a new disk, a new epoch)
    seq INTEGER NOT NULL,         -- its report number in that queue (never reused)
    t REAL NOT NULL,              -- when it was seen (Unix seconds)
    received REAL NOT NULL,       -- when this ground station first stored it
    kind TEXT NOT NULL,
    confidence REAL NOT NULL,     -- the detector's, 0..1
    east_m REAL NOT NULL,         -- where, in the fleet's frame
    north_m REAL NOT NULL,
    lat REAL NOT NULL,            -- ... and on the map (WGS84)
    lon REAL NOT NULL,
    sigma_m REAL NOT NULL,        -- the place's uncertainty, 1 sigma
    drone_east_m REAL NOT NULL,   -- where the drone was
    drone_north_m REAL NOT NULL,
    PRIMARY KEY (node, epoch, seq)
);
CREATE INDEX IF NOT EXISTS reports_received ON reports (received);
"""
ACK_EVERY_S = 0.2


class Taken(enum.Enum):
    NEW = "new"
    REPEAT = "repeat"
    CONFLICT = "conflict"


class StoreError(OSError):
    """The detections file cannot be opened or written."""


@dataclass(frozen=True, slots=True)
class Report:
    node: int
    epoch: int
    seq: int
    t: float
    received: float
    kind: str
    confidence: float
    east_m: float
    north_m: float
    lat: float
    lon: float
    sigma_m: float
    drone_east_m: float
    drone_north_m: float

    def json(self) -> str:
        return json.dumps(asdict(self))

    def line(self) -> str:
        return (f"{self.t:.1f}  drone {self.node} #{self.seq}  {self.kind} "
                f"({self.confidence:.2f})  {self.lat:.6f}, {self.lon:.6f}"
                f"  +-{self.sigma_m:.0f} m")  # fmt: skip


class DetectionStore:
    def __init__(self, path: Path | str, origin: GeoOrigin) -> None:
        self.path, self.origin = Path(path), origin
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, isolation_level=None, timeout=5.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.executescript(_SCHEMA)
        except (sqlite3.Error, OSError) as err:
            raise StoreError(f"detections file {self.path}: {err}") from None

    def close(self) -> None:
        self._db.close()

    def take(self, d: Detection, received: float) -> Taken:
        """Store ``d`` unless its (node, epoch, seq) is stored: NEW, REPEAT (the same
        report again), or CONFLICT (another report under that id: not taken, not acked)."""
        lat, lon, _ = enu_to_geodetic(d.target[0], d.target[1], 0.0, self.origin)
        before = self._db.total_changes
        self._db.execute(
            "INSERT OR IGNORE INTO reports VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (d.node, d.epoch, d.seq, d.t, received, d.kind, d.confidence, d.target[0],
             d.target[1], float(lat), float(lon), d.sigma_m, d.pos[0], d.pos[1]),
        )  # fmt: skip
        if self._db.total_changes > before:
            return Taken.NEW
        kept = self._db.execute(
            "SELECT t, kind, east_m, north_m FROM reports WHERE node = ? AND epoch = ? AND seq = ?",
            (d.node, d.epoch, d.seq),
        ).fetchone()
        same = kept == (d.t, d.kind, d.target[0], d.target[1])
        return Taken.REPEAT if same else Taken.CONFLICT

    def reports(
        self, since: float = float("-inf"), after_rowid: int = 0
    ) -> Iterator[tuple[int, Report]]:
        """(rowid, report) received at or after ``since``, past ``after_rowid``, in the
        order they were stored."""
        rows = self._db.execute(
            "SELECT rowid, * FROM reports WHERE received >= ? AND rowid > ? ORDER BY rowid",
            (since, after_rowid),
        )
        for rowid, *values in rows:
            yield rowid, Report(*values)

    def __len__(self) -> int:
        return self._db.execute("SELECT COUNT(*) FROM reports").fetchone()[0]


class DetectionDesk:
    """Hears ``gossip``'s detections, stores them in ``store``, acknowledges them."""

    def __init__(
        self, gossip: GossipNode, store: DetectionStore, clock: Callable[[], float]
    ) -> None:
        self.gossip, self.store, self._clock = gossip, store, clock
        self._unacked: defaultdict[tuple[int, int], set[int]] = defaultdict(set)
        self.new = self.repeated = self.conflicts = 0
        self.listeners: list[Callable[[Detection], None]] = []  # each new report, once
        gossip.on_detection(self._heard)

    def _heard(self, d: Detection) -> None:
        if d.seq <= 0:
            return  # a recorded (simulated) detection: no sender waits for an ack
        taken = self.store.take(d, self._clock())
        if taken is Taken.CONFLICT:  # a reused id (a forger ahead of the drone?): the
            self.conflicts += 1  # drone keeps it and sends it on, and we say so (1, 2, 4...)
            if self.conflicts & (self.conflicts - 1) == 0:
                _log.warning("drone %d sent another report under id %d/%d: not taken (%d so far)",
                             d.node, d.epoch, d.seq, self.conflicts)  # fmt: skip
            return
        if taken is Taken.NEW:
            self.new += 1
            for listener in self.listeners:
                listener(d)
        else:
            self.repeated += 1
        self._unacked[(d.node, d.epoch)].add(d.seq)

    def acknowledge(self) -> int:
        """Send the acks owed; how many reports they cover."""
        owed, self._unacked = self._unacked, defaultdict(set)
        now = self._clock()
        for (node, epoch), seqs in owed.items():
            ordered = sorted(seqs)
            for i in range(0, len(ordered), 512):
                ack = DetectionAck(node, ordered[i : i + 512], now, epoch)
                self.gossip.publish_detection_ack(ack)
        return sum(len(s) for s in owed.values())

    async def run(self) -> None:
        """Acknowledge every ACK_EVERY_S until cancelled."""
        while True:
            await asyncio.sleep(ACK_EVERY_S)
            try:
                self.acknowledge()
            except Exception as err:  # a closed session: the drones resend, nothing lost
                _log.warning("acknowledging detections failed: %r", err)
