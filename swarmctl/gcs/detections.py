"""The ground station's detections: every report the drones send, stored once (SQLite)
and acknowledged, so a drone forgets only what is safely on the ground.

``DetectionStore`` is the file (docs/detections.md has its schema); ``DetectionDesk``
hears the fleet, stores each (node, seq) once and acknowledges what it stored (again when
a report comes again: the first acknowledgement may have been lost). Several desks may
share one file: the primary key takes each report once whoever hears it first.
"""

from __future__ import annotations

import asyncio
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
    seq INTEGER NOT NULL,         -- its report number (never reused by that drone)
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
    PRIMARY KEY (node, seq)
);
CREATE INDEX IF NOT EXISTS reports_received ON reports (received);
"""
ACK_EVERY_S = 0.2


class StoreError(OSError):
    """The detections file cannot be opened or written."""


@dataclass(frozen=True, slots=True)
class Report:
    node: int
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

    def take(self, d: Detection, received: float) -> bool:
        """Store ``d`` unless this (node, seq) is already stored; True if it was new."""
        lat, lon, _ = enu_to_geodetic(d.target[0], d.target[1], 0.0, self.origin)
        before = self._db.total_changes
        self._db.execute(
            "INSERT OR IGNORE INTO reports VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (d.node, d.seq, d.t, received, d.kind, d.confidence, d.target[0], d.target[1],
             float(lat), float(lon), d.sigma_m, d.pos[0], d.pos[1]),
        )  # fmt: skip
        return self._db.total_changes > before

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
        self._unacked: defaultdict[int, set[int]] = defaultdict(set)
        self.new = self.repeated = 0
        self.listeners: list[Callable[[Detection], None]] = []  # each new report, once
        gossip.on_detection(self._heard)

    def _heard(self, d: Detection) -> None:
        if d.seq <= 0:
            return  # a recorded (simulated) detection: no sender waits for an ack
        if self.store.take(d, self._clock()):
            self.new += 1
            for listener in self.listeners:
                listener(d)
        else:
            self.repeated += 1
        self._unacked[d.node].add(d.seq)

    def acknowledge(self) -> int:
        """Send the acks owed; how many reports they cover."""
        owed, self._unacked = self._unacked, defaultdict(set)
        now = self._clock()
        for node, seqs in owed.items():
            ordered = sorted(seqs)
            for i in range(0, len(ordered), 512):
                self.gossip.publish_detection_ack(DetectionAck(node, ordered[i : i + 512], now))
        return sum(len(s) for s in owed.values())

    async def run(self) -> None:
        """Acknowledge every ACK_EVERY_S until cancelled."""
        while True:
            await asyncio.sleep(ACK_EVERY_S)
            try:
                self.acknowledge()
            except Exception as err:  # a closed session: the drones resend, nothing lost
                _log.warning("acknowledging detections failed: %r", err)
