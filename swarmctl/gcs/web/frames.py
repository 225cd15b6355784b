"""What the map shows at one instant, as plain JSON: drones, networks, links, detections.

Pure: the live server and the replay build their frames here from the states they hold,
so a recorded flight looks exactly as it did live. A drone is ``ok`` while its states
arrive, ``stale`` once it has been silent for a few state periods, and ``lost`` once it
has been silent for the gossip timeout or its session ended: a lost drone stays on the
map (greyed, where it was last heard) instead of vanishing, and counts in no network.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial import cKDTree

from swarmctl.gcs.observe import flag_names, networks_of
from swarmctl.gossip.messages import Ack, Command, Detection, NodeState, RootBeacon, in_network

LINKS_PER_DRONE = 4  # beyond this many links per drone the map draws a thinned set
DETECTIONS_SHOWN = 300  # newest detections drawn (older ones fade out of the frame)
LOG_SHOWN = 40  # newest command/Ack lines listed


@dataclass(frozen=True)
class FrameSettings:
    comm_range_m: float
    stale_after_s: float  # silent this long: stale
    lost_after_s: float  # silent this long (or token gone): lost


def status_of(age_s: float, token_up: bool, settings: FrameSettings) -> str:
    if not token_up or age_s > settings.lost_after_s:
        return "lost"
    return "stale" if age_s > settings.stale_after_s else "ok"


def _r(v: float, digits: int = 1) -> float | None:
    return round(v, digits) if math.isfinite(v) else None


def links(points: np.ndarray, r_comm: float) -> tuple[list[int], int]:
    """Index pairs (flat: i0, j0, i1, j1, ...) of points within ``r_comm`` of each other to
    draw, and how many such pairs there are. A dense swarm has far more links than a
    screen can show (1,000 drones just deployed: 20,000, a solid blob that takes a laptop
    seconds to draw), so beyond ``LINKS_PER_DRONE`` per drone only the minimum spanning
    forest (which joins exactly what the links join: a gap stays a gap) and each drone's
    two nearest links are drawn."""
    n = len(points)
    if n < 2:
        return [], 0
    tree = cKDTree(points)
    pairs = tree.query_pairs(r_comm, output_type="ndarray")
    if len(pairs) <= LINKS_PER_DRONE * n:
        return pairs.ravel().tolist(), len(pairs)
    a, b = pairs[:, 0], pairs[:, 1]
    length = np.hypot(*(points[a] - points[b]).T) + 1e-9  # 0 would be "no edge"
    forest = minimum_spanning_tree(coo_matrix((length, (a, b)), shape=(n, n))).tocoo()
    _, nearest = tree.query(points, k=3, distance_upper_bound=r_comm)
    near_a = np.repeat(np.arange(n), 2)
    near_b = nearest[:, 1:].ravel()
    found = near_b < n  # missing neighbours come back as index n
    shown = np.concatenate(
        [
            np.stack([forest.row, forest.col], axis=1),
            np.stack([near_a[found], near_b[found]], axis=1),
        ]
    )
    shown = np.unique(np.sort(shown, axis=1), axis=0)
    return shown.ravel().tolist(), len(pairs)


def log_line(t: float, msg: Command | Ack) -> dict[str, object]:
    if isinstance(msg, Command):
        what = msg.action.value
        if msg.point is not None:
            what += f" to ({msg.point[0]:.0f}, {msg.point[1]:.0f})"
        if msg.channel is not None:
            what += f" channel {msg.channel}"
        return {"t": t, "text": f"-> {msg.target}: {what}", "ok": True}
    text = f"<- {msg.node}: {'ok' if msg.ok else 'refused'}" + (
        f" ({msg.reason})" if msg.reason else ""
    )
    return {"t": t, "text": text, "ok": msg.ok}


def build_frame(
    states: Iterable[NodeState],
    now: float,
    settings: FrameSettings,
    *,
    alive: frozenset[int] | None = None,
    detections: Sequence[tuple[float, Detection]] = (),
    beacons: Iterable[RootBeacon] = (),
    log: Sequence[dict[str, object]] = (),
    t_shown: float | None = None,
) -> dict[str, object]:
    """One frame at ``now`` (the clock states' ``t`` are on). ``alive``: drones whose
    liveliness token is up (None: not known, as in a replay). ``t_shown``: the time the
    page prints (a replay's position; default ``now``)."""
    states = sorted(states, key=lambda s: s.id)
    ages = [now - s.t for s in states]
    status = [
        status_of(age, alive is None or s.id in alive, settings)
        for s, age in zip(states, ages, strict=True)
    ]
    heard = [s for s, st in zip(states, status, strict=True) if st != "lost"]
    networks_seen = networks_of(heard, settings.comm_range_m)
    flying = [i for i, (s, st) in enumerate(zip(states, status, strict=True))
              if st != "lost" and in_network(s)]  # fmt: skip
    pos = np.array([states[i].pos for i in flying], dtype=float).reshape(-1, 2)
    pairs, link_count = links(pos, settings.comm_range_m)
    drones = [
        {
            "id": s.id, "ch": s.channel, "role": s.role.value, "phase": s.phase,
            "mode": s.mode, "batt": _r(s.battery, 3), "age": _r(age, 2), "status": st,
            "x": _r(s.pos[0]), "y": _r(s.pos[1]), "cx": _r(s.centre[0]), "cy": _r(s.centre[1]),
            "vx": _r(s.vel[0], 2), "vy": _r(s.vel[1], 2), "alt": _r(s.alt_m),
            "flags": list(flag_names(s.flags)), "net": in_network(s), "why": s.why,
        }
        for s, age, st in zip(states, ages, status, strict=True)
    ]  # fmt: skip
    targets = {
        b.channel: [_r(b.target[0]), _r(b.target[1])] for b in beacons if b.target is not None
    }
    networks = [
        {
            "channel": n.channel, "root": n.root, "size": len(n.members),
            "connected": n.connected, "cx": _r(n.centroid[0]), "cy": _r(n.centroid[1]),
            "extent": _r(n.extent_m), "target": targets.get(n.channel),
        }
        for n in networks_seen
    ]  # fmt: skip
    return {
        "type": "frame",
        "t": t_shown if t_shown is not None else now,
        "now": now,
        "drones": drones,
        "links": [flying[k] for k in pairs],  # indices into drones
        "link_count": link_count,
        "networks": networks,
        "detections": [
            {"t": round(t, 2), "node": d.node, "x": _r(d.target[0]), "y": _r(d.target[1])}
            for t, d in detections[-DETECTIONS_SHOWN:]
        ],
        "log": list(log[-LOG_SHOWN:]),
    }

