"""What the ground station sees: networks (channels) and drones, from the states it hears."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from swarmctl.core.network import component_labels, neighbour_csr
from swarmctl.gossip.messages import Flag, NodeState, Role, in_network


@dataclass(frozen=True)
class DroneRow:
    id: int
    channel: int
    role: str
    phase: str
    mode: str
    battery: float  # 0..1, NaN unknown
    age_s: float  # since its last state
    x: float
    y: float
    cx: float  # circle centre
    cy: float
    alt_m: float
    flags: list[str]
    why: str = ""  # hands off: whose it is (NodeState.why)


@dataclass(frozen=True)
class Network:
    channel: int
    root: int | None  # the drone announcing role root, None if none is heard
    members: list[int]  # in the network (flying it), root included
    centroid: tuple[float, float]
    extent_m: float  # farthest member from the centroid
    connected: bool  # one component of the comm graph (R_comm)


@dataclass(frozen=True)
class SwarmView:
    networks: list[Network]
    drones: list[DroneRow]

    def network(self, channel: int) -> Network | None:
        return next((n for n in self.networks if n.channel == channel), None)

    def to_dict(self) -> dict[str, object]:
        def clean(v: object) -> object:
            return None if isinstance(v, float) and not math.isfinite(v) else v

        return {
            "networks": [asdict(n) for n in self.networks],
            "drones": [{k: clean(v) for k, v in asdict(d).items()} for d in self.drones],
        }


def connected(points: np.ndarray, r_comm: float) -> bool:
    n = len(points)
    if n <= 1:
        return True
    key, alive = np.zeros(n, dtype=np.int64), np.ones(n, dtype=bool)
    ptr, idx = neighbour_csr(points, key, alive, np.arange(n, dtype=np.int64), r_comm, n)
    return len(set(component_labels(ptr, idx).tolist())) == 1


@functools.lru_cache(maxsize=256)
def flag_names(flags: int) -> tuple[str, ...]:
    return tuple(str(f.name) for f in Flag if f and flags & f)


def observe(states: Sequence[NodeState], now: float, r_comm: float) -> SwarmView:
    drones = [
        DroneRow(
            id=s.id,
            channel=s.channel,
            role=s.role.value,
            phase=s.phase,
            mode=s.mode,
            battery=s.battery,
            age_s=now - s.t,
            x=s.pos[0],
            y=s.pos[1],
            cx=s.centre[0],
            cy=s.centre[1],
            alt_m=s.alt_m,
            flags=list(flag_names(s.flags)),
            why=s.why,
        )
        for s in sorted(states, key=lambda s: s.id)
    ]
    return SwarmView(networks_of(states, r_comm), drones)


def networks_of(states: Sequence[NodeState], r_comm: float) -> list[Network]:
    """Each channel's network: the drones flying it (in_network), its root, whether the
    communication graph holds it together."""
    networks = []
    for channel in sorted({s.channel for s in states}):
        members = [s for s in states if s.channel == channel and in_network(s)]
        if not members:
            continue
        roots = [s.id for s in members if s.role is Role.ROOT]
        pos = np.array([s.pos for s in members], dtype=float)
        centroid = pos.mean(axis=0)
        networks.append(
            Network(
                channel=channel,
                root=min(roots) if roots else None,
                members=sorted(s.id for s in members),
                centroid=(float(centroid[0]), float(centroid[1])),
                extent_m=float(np.linalg.norm(pos - centroid, axis=1).max()),
                connected=connected(pos, r_comm),
            )
        )
    return networks


def format_view(view: SwarmView) -> str:
    """The text form of ``gcs status``."""
    lines = ["channel  root  members  centroid (m)        extent  connected"]
    for n in view.networks:
        root = "-" if n.root is None else str(n.root)
        lines.append(
            f"{n.channel:>7}  {root:>4}  {len(n.members):>7}  "
            f"({n.centroid[0]:7.1f}, {n.centroid[1]:7.1f})  {n.extent_m:6.1f}  "
            f"{'yes' if n.connected else 'NO'}"
        )
    lines.append("")
    lines.append("  id  ch  role     phase        mode      batt   age   x (m)   y (m)  alt")
    for d in view.drones:
        batt = "  -  " if not math.isfinite(d.battery) else f"{d.battery * 100:4.0f}%"
        lines.append(
            f"{d.id:>4} {d.channel:>3}  {d.role:<8} {d.phase:<12} {d.mode:<8} {batt} "
            f"{d.age_s:5.1f} {d.x:7.1f} {d.y:7.1f} {d.alt_m:4.0f}"
            + (f"  {','.join(d.flags)}" if d.flags else "")
            + (f"  ({d.why})" if d.why else "")
        )
    return "\n".join(lines)
