"""Score a recorded flight as the simulator scores a run: event detection ratio (EDR).

The recording's states are resampled onto a regular grid (the drones' positions as the
ground station last heard them), so the simulator's own detection code
(``core.events.detect_events``) applies unchanged. A second score, the delivered EDR,
counts a detection only when the detecting drone could pass it on to its root at that
moment: the part of the monitoring a network actually reports.

Times: every time here is in seconds after an origin ``t0`` on the recorder's wall clock
(default: the header's ``started``). State times are the recorder's receive times, one
clock for every drone; event starts are relative to the same ``t0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, as sim.plot
import matplotlib.pyplot as plt
import msgspec
import numpy as np
from matplotlib.patches import Rectangle

from swarmctl.config import Config
from swarmctl.core.events import EventModel, EventSet, detect_events, event_detection_ratio
from swarmctl.core.network import component_labels, neighbour_csr
from swarmctl.core.seeds import seed_streams
from swarmctl.gossip.messages import Flag, NodeState, Role
from swarmctl.recording.format import Header, Recording

STALE_S = 3.0  # a drone unheard this long is absent (the gossip neighbour timeout, SPEC 6)


@dataclass(frozen=True)
class FlightTracks:
    """Per grid time and drone: position (NaN if absent), channel (-1), connected to root."""

    t0: float  # origin (recorder wall time, s)
    times: np.ndarray  # (T,) s after t0, step dt
    ids: np.ndarray  # (n,) drone ids, ascending
    pos: np.ndarray  # (T, n, 2) m, swarm ENU
    channel: np.ndarray  # (T, n) int64
    connected: np.ndarray  # (T, n) bool: in one comm component with its channel's root


def tracks_from(
    recording: Recording, dt: float | None = None, t0: float | None = None, stale_s: float = STALE_S
) -> FlightTracks:
    """Resample the recorded states onto a grid from the first to the last state.

    A drone is absent (NaN) before its first state, when its last state is older than
    ``stale_s``, and while it reports ON_GROUND: a landed drone does not monitor.
    ``dt`` (default the header's dt_s) must not exceed the shortest event, dT_m.
    """
    hdr = recording.header
    dt = hdr.dt_s if dt is None else dt
    t0 = hdr.started if t0 is None else t0
    if not dt > 0:
        raise ValueError(f"grid step must be positive, got {dt}")
    by_id: dict[int, list[tuple[float, NodeState]]] = {}
    for t, msg in recording.lines:
        if isinstance(msg, NodeState):
            by_id.setdefault(msg.id, []).append((t, msg))
    if not by_id:
        raise ValueError(f"{recording.path}: no drone states recorded")
    for rows in by_id.values():
        rows.sort(key=lambda r: r[0])  # stable: arrival order on equal receive times
    first = min(rows[0][0] for rows in by_id.values())
    last = max(rows[-1][0] for rows in by_id.values())
    grid = first + np.arange(math.floor((last - first) / dt + 1e-9) + 1) * dt
    ids = np.array(sorted(by_id), dtype=np.int64)
    shape = (grid.size, ids.size)
    pos = np.full((*shape, 2), np.nan)
    channel = np.full(shape, -1, dtype=np.int64)
    is_root = np.zeros(shape, dtype=bool)
    for col, node in enumerate(ids):
        rows = by_id[int(node)]
        ts = np.array([t for t, _ in rows])
        k = np.searchsorted(ts, grid, side="right") - 1
        seen = k >= 0
        kk = np.where(seen, k, 0)
        states = [s for _, s in rows]
        flying = np.array([not s.flags & Flag.ON_GROUND for s in states])
        present = seen & (grid - ts[kk] <= stale_s) & flying[kk]
        pos[present, col] = np.array([s.pos for s in states], dtype=float)[kk[present]]
        channel[present, col] = np.array([s.channel for s in states])[kk[present]]
        roots = np.array([s.role is Role.ROOT for s in states])
        is_root[present, col] = roots[kk[present]]
    connected = _connected(pos, channel, is_root, ids, recording.header.comm_range_m)
    return FlightTracks(t0, grid - t0, ids, pos, channel, connected)


def _connected(
    pos: np.ndarray, channel: np.ndarray, is_root: np.ndarray, ids: np.ndarray, r_comm: float
) -> np.ndarray:
    """Per time: which present drones share a comm component (same channel, R_comm hops)
    with their channel's root (the lowest id announcing root, as the ground station)."""
    out = np.zeros(channel.shape, dtype=bool)
    n = ids.size
    for k in range(channel.shape[0]):
        present = channel[k] >= 0
        if not present.any():
            continue
        key = np.where(present, channel[k], 0)
        ptr, idx = neighbour_csr(pos[k], key, present, ids, r_comm, n, by_id=False)
        labels = component_labels(ptr, idx)
        for c in np.unique(channel[k][present]):
            roots = np.flatnonzero(present & (channel[k] == c) & is_root[k])
            if roots.size:  # ids ascend, so the first root row has the lowest id
                out[k] |= (channel[k] == c) & (labels == labels[roots[0]]) & present
    return out


def flight_window(recording: Recording, t0: float | None = None) -> tuple[float, float]:
    """(start, duration) of the recorded states, start in s after ``t0``: the window to
    draw events over with ``events_for``."""
    t0 = recording.header.started if t0 is None else t0
    ts = [t for t, m in recording.lines if isinstance(m, NodeState)]
    if not ts:
        raise ValueError(f"{recording.path}: no drone states recorded")
    return min(ts) - t0, max(ts) - min(ts)


# --- events ----------------------------------------------------------------------------
class _EventRow(msgspec.Struct, forbid_unknown_fields=True):
    start: float  # s after the flight's t0
    period: float
    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    region: int = 0


class _EventsFile(msgspec.Struct, forbid_unknown_fields=True):
    events: list[_EventRow]
    t0: float | None = None  # the wall time the starts are relative to, if known
    version: int = 1


def save_events(path: str | Path, events: EventSet, t0: float | None = None) -> Path:
    """Write ``events`` as JSON: {"version": 1, "t0": t0, "events": [{start, period, x, y,
    vx, vy, region}]}, start in s after the flight's origin ``t0`` (recorder wall time)."""
    rows = [
        _EventRow(float(s), float(p), float(o[0]), float(o[1]), float(v[0]), float(v[1]), int(r))
        for s, p, o, v, r in zip(*events, strict=True)
    ]
    path = Path(path)
    path.write_bytes(msgspec.json.format(msgspec.json.encode(_EventsFile(rows, t0))) + b"\n")
    return path


def load_events(path: str | Path) -> tuple[EventSet, float | None]:
    """Events from ``save_events``'s file (or a bare list of event objects) and its t0."""
    path = Path(path)
    try:
        data = path.read_bytes()
        stripped = data.lstrip()
        if stripped.startswith(b"["):
            file = _EventsFile(msgspec.json.decode(stripped, type=list[_EventRow]))
        else:
            file = msgspec.json.decode(data, type=_EventsFile)
    except OSError as err:
        raise ValueError(f"{path}: cannot read events ({err.strerror})") from None
    except (msgspec.DecodeError, msgspec.ValidationError) as err:
        raise ValueError(f"{path}: not an events file ({' '.join(str(err).split())})") from None
    rows = file.events
    events = EventSet(
        start=np.array([r.start for r in rows], dtype=float),
        period=np.array([r.period for r in rows], dtype=float),
        origin=np.array([(r.x, r.y) for r in rows], dtype=float).reshape(-1, 2),
        velocity=np.array([(r.vx, r.vy) for r in rows], dtype=float).reshape(-1, 2),
        region=np.array([r.region for r in rows], dtype=np.int8),
    )
    return events, file.t0


def events_for(
    config: Config,
    model: EventModel,
    seed: int,
    start: float,
    duration: float,
    field: tuple[float, float, float, float] | None = None,
) -> EventSet:
    """The simulator's events of ``seed`` (its event stream, its draw order) over a
    ``duration``-long flight, shifted to open at ``start`` s after the analysis t0
    (``flight_window`` gives both), in ``field`` (x_min, y_min, x_max, y_max; the
    recording's own, from its header) or else the config's."""
    if not duration > 0:
        raise ValueError(f"flight duration must be positive, got {duration}")
    if abs(start) > 1e6:
        raise ValueError(f"start {start:g} looks like a wall time; pass seconds after t0")
    overrides: dict[str, object] = {"sim.duration_s": float(duration)}
    x0 = y0 = 0.0
    if field is not None:
        x0, y0, x1, y1 = field
        overrides |= {"field.x_size_m": x1 - x0, "field.y_size_m": y1 - y0}
    cfg = config.with_overrides(overrides)
    _, rng, _ = seed_streams(seed)
    ev = cfg.draw_events(EventModel(model), rng)
    return ev._replace(start=ev.start + start, origin=ev.origin + np.array([x0, y0]))


def flight_events(
    recording: Recording, config: Config, model: EventModel, seed: int
) -> tuple[EventSet, float]:
    """The simulator's events of ``seed`` drawn over the recorded flight's window in its
    own field (``swarmctl analyze --events-model``, the demo's score), and their t0."""
    t0 = recording.header.started
    start, duration = flight_window(recording, t0)
    events = events_for(config, model, seed, start, max(duration, 1.0), recording.header.field)
    return events, t0


def inside_field(tracks: FlightTracks, field: tuple[float, float, float, float]) -> float:
    """Share of the drones' present samples that lie inside ``field`` (NaN if none): a
    flight outside the field it is scored on cannot see its events."""
    x0, y0, x1, y1 = field
    p = tracks.pos.reshape(-1, 2)
    present = np.isfinite(p).all(axis=1)
    if not present.any():
        return math.nan
    p = p[present]
    inside = (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
    return float(inside.mean())


# --- analysis --------------------------------------------------------------------------
@dataclass(frozen=True)
class FlightAnalysis:
    header: Header
    tracks: FlightTracks
    events: EventSet
    detected: np.ndarray  # (m,) seen by some present drone
    delivered: np.ndarray  # (m,) seen by a drone connected to its root at that sample
    edr: float  # detected / events starting before the flight's end (NaN if none)
    delivered_edr: float
    t_end: float  # the flight's end, s after t0
    duration: float  # last grid time - first (s)
    drones: list[int]
    counts: dict[str, int]
    in_field: float  # share of the drones' samples inside the recorded field

    def to_dict(self) -> dict[str, object]:
        """The JSON form (NaN as null)."""
        ev, end = self.events, self.t_end

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "fleet": self.header.fleet,
            "t0": self.tracks.t0,
            "duration_s": self.duration,
            "drones": self.drones,
            "edr": num(self.edr),
            "delivered_edr": num(self.delivered_edr),
            "counts": self.counts,
            "in_field": num(self.in_field),
            "events": [
                {
                    "start": float(ev.start[e]),
                    "period": float(ev.period[e]),
                    "x": float(ev.origin[e, 0]),
                    "y": float(ev.origin[e, 1]),
                    "counted": bool(ev.start[e] < end),
                    "detected": bool(self.detected[e]),
                    "delivered": bool(self.delivered[e]),
                }
                for e in range(ev.start.size)
            ],
        }


    def report(self, plot: Path | None = None) -> dict[str, object]:
        """The JSON object of ``swarmctl analyze --json`` (NaN as null)."""

        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "edr": num(self.edr),
            "delivered_edr": num(self.delivered_edr),
            "drones": len(self.drones),
            "duration_s": self.duration,
            "counts": self.counts,
            "in_field": num(self.in_field),
            "plot": str(plot) if plot else None,
        }

    def summary(self) -> str:
        c = self.counts
        return (
            f"EDR {self.edr:.4f}, delivered EDR {self.delivered_edr:.4f} "
            f"({c['detected']} of {c['counted']} events seen; {len(self.drones)} drones, "
            f"{self.duration:.0f} s, {self.in_field:.0%} of their samples in the field)"
        )

    def field_note(self) -> str | None:
        """A warning when the drones flew mostly outside the field they are scored in."""
        if self.in_field >= 0.5:
            return None
        x0, y0, x1, y1 = self.header.field
        return (
            f"note: the drones flew mostly outside the recorded field ({x0:g},{y0:g})-"
            f"({x1:g},{y1:g}) m, where the events are: check fleet.origin and the homes"
        )


def analyze(
    recording: Recording, events: EventSet, t0: float | None = None, dt: float | None = None
) -> FlightAnalysis:
    """EDR and delivered EDR of a recorded flight against ``events`` (starts after t0)."""
    tr = tracks_from(recording, dt, t0)
    r_s = recording.header.sensing_range_m
    detected = detect_events(tr.times, tr.pos, events, r_s)
    reachable = np.where(tr.connected[..., None], tr.pos, np.nan)
    delivered = detect_events(tr.times, reachable, events, r_s)
    t_end = float(tr.times[-1])
    counted = events.start < t_end
    counts = {
        "events": int(events.start.size),
        "counted": int(counted.sum()),
        "detected": int((detected & counted).sum()),
        "delivered": int((delivered & counted).sum()),
        "states": sum(isinstance(m, NodeState) for _, m in recording.lines),
        "samples": int(tr.times.size),
        "skipped_lines": recording.skipped,
    }
    return FlightAnalysis(
        header=recording.header,
        tracks=tr,
        events=events,
        detected=detected,
        delivered=delivered,
        edr=event_detection_ratio(detected, events, t_end),
        delivered_edr=event_detection_ratio(delivered, events, t_end),
        t_end=t_end,
        duration=float(tr.times[-1] - tr.times[0]),
        drones=[int(i) for i in tr.ids],
        counts=counts,
        in_field=inside_field(tr, recording.header.field),
    )


def plot_flight(analysis: FlightAnalysis, path: str | Path) -> Path:
    """Drone tracks and the events counted: delivered, seen but not delivered, missed."""
    a, path = analysis, Path(path)
    x0, y0, x1, y1 = a.header.field
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=1.5))
    colours = plt.get_cmap("tab10")
    for i in range(len(a.drones)):
        ax.plot(*a.tracks.pos[:, i].T, lw=0.6, alpha=0.7, color=colours(i % 10))
    counted = a.events.start < a.t_end
    groups = [
        (counted & a.delivered, dict(color="tab:green", marker="o"), "delivered"),
        (counted & a.detected & ~a.delivered, dict(color="tab:orange", marker="s"), "seen only"),
        (counted & ~a.detected, dict(color="tab:red", marker="x"), "missed"),
    ]
    for mask, style, name in groups:
        ax.scatter(*a.events.origin[mask].T, s=22, label=f"{name} ({mask.sum()})", **style)
    ax.set_title(
        f"{a.header.fleet}: {len(a.drones)} drones, {a.duration:.0f} s: "
        f"EDR {a.edr:.2f}, delivered {a.delivered_edr:.2f}"
    )
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
